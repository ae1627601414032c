#!/usr/bin/env bash
# One GPU session's measurements on a lent device machine (docs/performance.md, docs/accuracy.md, issue of the
# paper-scale run), run from the checkout there with warp staged under /tmp/site. Everything it measures goes
# to $OUT as it comes:
#   1. the engine benchmark (BENCH=full: float64 and mixed with the launch variants tuned at R = 1000 and
#      float32 with block 128, 64 registers, R = 1 ... 4000; BENCH=quick: R = 1 and 1000 of each, float64 also
#      R = 100; BENCH=0: none), after its check against the stored CPU result; BENCH_PREC="float64 mixed"
#      limits either to those precisions (a call of a few minutes each)  -> $OUT/engine.json
#   1a. (PROFILE=R, default 0: none) where the step's time goes on R worlds, per precision: kernel times, registers
#      and occupancy, the achieved bandwidth, the occupancy scan, the shuffled-order probe, one world's split into
#      kernel and graph, Nsight Compute where ncu is there (tools/profile_gpu.py)  -> $OUT/gpu_profile.json
#   1b. (PROTO=R, default 0: none) the protocol's phases on R worlds beside the step alone, each bounded to
#      PROTO_SECONDS s (default 90), in the scene's precision or PREC's first (tools/bench_protocol.py)
#      -> $OUT/protocol.json
#   1c. (AB_BASE=FOLDER, default none) this tree's engine against the one in FOLDER (another version's warpgran/ and
#      tools/, e.g. `git archive main warpgran tools scenes pyproject.toml | tar -x -C .dev/base`, carried), side by
#      side at R = AB_WORLDS (default "1 1000"), each precision's best launch, both ending in the same state bit for
#      bit (tools/bench_gpu_ab.py)  -> $OUT/gpu_ab.json
#   2. the work-precision diagrams on the GPU (unless WP=0)    -> $OUT/work_precision_cuda.{json,png}
#   3. (unless PAPER=0) the paper-scale run, started detached (tools/paper_run.py): FILL_SEEDS hoppers from fill seed SEED at
#      Gamma = 14, censored at T_MAX periods, stopping itself after TIME_LIMIT s, in the scene's precision or
#      PREC (float64 / mixed); this script then waits WAIT s and exports what it has written  -> $OUT/paper/
#      With PREC="float64 mixed" one run per precision starts, side by side on the same GPU and the same fill
#      seeds (the hopper-level comparison of the precisions; a few hundred worlds leave an H100 half idle, so
#      two runs cost little more than one)  -> $OUT/paper-float64/, $OUT/paper-mixed/
#      SET="KEY=VALUE ..." runs the scene with those keys changed (tools/paper_run.py start --set), e.g.
#      SET="readings.wall_mass=particle" or SET="readings.outlet=centre" for the paper's unstated choices
#      (docs/paper_run.md); report such parts apart from those of the default readings
# Later commands continue with: python tools/paper_run.py wait --dir .dev/paper --seconds S --export $OUT/paper
# (or --dir .dev/paper-PREC --export $OUT/paper-PREC for each PREC of a side-by-side pair)
set -u
# the device has no package registry: pure-Python and cp312 dependencies (pydantic, tqdm) travel in .dev/pyd
# (tools/gpu_pydeps.sh builds it; carry it once per machine beside a warp half)
export PYTHONPATH=/tmp/site:$PWD/.dev/pyd:$PWD PYTHONUNBUFFERED=1
: "${AB_BASE:=}" "${AB_WORLDS:=1 1000}" "${BENCH_PREC:=}" "${PROFILE:=0}" "${PROTO:=0}" "${PROTO_SECONDS:=90}" "${SET:=}" "${PREC:=}" "${FILL_SEEDS:=224}" "${SEED:=1}" "${T_MAX:=20000}" "${TIME_LIMIT:=700}" "${WAIT:=300}" "${WP:=1}" "${BENCH:=full}" "${PAPER:=1}"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
t0=$(date +%s)
wanted() { [ -z "$BENCH_PREC" ] || [[ " $BENCH_PREC " == *" $1 "* ]]; }
if [ "$BENCH" = full ]; then
    wanted float64 && python tools/bench_engine.py --device cuda --precision float64 --tune --grain-steps 2e9 \
        --out "$OUT/engine.json"
    wanted float32 && python tools/bench_engine.py --device cuda --precision float32 --block-dim 128 \
        --max-registers 64 --grain-steps 2e9 --out "$OUT/engine.json"
    wanted mixed && python tools/bench_engine.py --device cuda --precision mixed --tune --grain-steps 2e9 \
        --out "$OUT/engine.json"
elif [ "$BENCH" = quick ]; then  # a short lease: the two precisions at 1, 100 and 1000 worlds, no tuning
    wanted float64 && python tools/bench_engine.py --device cuda --precision float64 --block-dim 128 \
        --worlds 1 100 1000 --grain-steps 1e9 --repeats 3 --out "$OUT/engine.json"
    wanted float32 && python tools/bench_engine.py --device cuda --precision float32 --block-dim 128 \
        --max-registers 64 --worlds 1 1000 --grain-steps 1e9 --repeats 3 --out "$OUT/engine.json"
    # mixed: 80 registers uncapped and at the cap, no spills (tools/kernel_registers.py): 6 blocks of 128 per SM
    wanted mixed && python tools/bench_engine.py --device cuda --precision mixed --block-dim 128 \
        --max-registers 80 --worlds 1 1000 --grain-steps 1e9 --repeats 3 --out "$OUT/engine.json"
fi
echo "bench: $(( $(date +%s) - t0 )) s"
if [ -n "$AB_BASE" ]; then
    python tools/bench_gpu_ab.py --base "$AB_BASE" --device cuda --worlds $AB_WORLDS --out "$OUT/gpu_ab.json"
    echo "a/b: $(( $(date +%s) - t0 )) s"
fi
if [ "$PROFILE" != 0 ]; then
    python tools/profile_gpu.py --device cuda --worlds "$PROFILE" --one-world --ncu --out "$OUT/gpu_profile.json"
    echo "profile: $(( $(date +%s) - t0 )) s"
fi
if [ "$PROTO" != 0 ]; then
    first_prec=${PREC%% *}
    python tools/bench_protocol.py --device cuda --worlds "$PROTO" --pool-seconds "$PROTO_SECONDS" \
        --vib-seconds "$PROTO_SECONDS" ${first_prec:+--precision "$first_prec"} --out "$OUT/protocol.json"
    echo "protocol: $(( $(date +%s) - t0 )) s"
fi
if [ "$WP" = 1 ]; then
    python tools/work_precision.py --device cuda && cp docs/benchmarks/work_precision_cuda.json \
        docs/images/work_precision_cuda.png "$OUT/"
    echo "work-precision: $(( $(date +%s) - t0 )) s"
fi
[ "$PAPER" = 1 ] || exit 0
set -- $PREC
if [ $# -le 1 ]; then
    runs=paper
else
    runs=$(printf 'paper-%s ' "$@")
fi
for run in $runs; do
    prec=${run#paper}; prec=${prec#-}; prec=${prec:-$PREC}
    mkdir -p ".dev/$run"
    sets=(); for kv in $SET; do sets+=(--set "$kv"); done
    python tools/paper_run.py start --dir ".dev/$run" ${sets[@]+"${sets[@]}"} -- scenes/hopper_paper.toml --device cuda \
        --fill-seeds "$FILL_SEEDS" --slots "$FILL_SEEDS" --seed "$SEED" --gamma 14 --t-max "$T_MAX" \
        --time-limit "$TIME_LIMIT" ${prec:+--precision "$prec"} --out ".dev/$run/paper.h5"
done
first=1
for run in $runs; do  # the first waits WAIT s, the others only export what they have then
    python tools/paper_run.py wait --dir ".dev/$run" --seconds "$([ $first = 1 ] && echo "$WAIT" || echo 1)" \
        --export "$OUT/$run"
    first=0
done
