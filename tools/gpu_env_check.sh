#!/usr/bin/env bash
# Before a GPU session: run warpgran as the lent machine will, on this machine's CPU. The device has Python 3.12
# with numpy, h5py, scipy, matplotlib and pytest and no package registry; warp travels in .dev/gpu-a, -b and the
# other runtime dependencies in .dev/pyd (tools/gpu_pydeps.sh). This builds a Python 3.12 venv with only those
# packages plus warp-lang, puts .dev/pyd and the checkout on PYTHONPATH as tools/gpu_session.sh does, imports every
# module of the package, runs the small scene for a moment and asks the GPU tools for their help. A dependency the
# device lacks fails here, not in the first minute of a lease (a missing pydantic once cost a whole machine).
#   PY312=/path/to/python3.12 bash tools/gpu_env_check.sh
set -eu
py=${PY312:-$(command -v python3.12)}
env_dir=${ENV_DIR:-/tmp/warpgran-device-env}
warp=$(sed -n 's/.*"warp-lang==\([0-9.]*\)".*/\1/p' pyproject.toml)
[ -d .dev/pyd ] || bash tools/gpu_pydeps.sh
if [ ! -x "$env_dir/bin/python" ]; then
    "$py" -m venv "$env_dir"
    "$env_dir/bin/pip" install -q numpy h5py scipy matplotlib pytest "warp-lang==$warp"
fi
export PYTHONPATH=$PWD/.dev/pyd:$PWD PYTHONUNBUFFERED=1
p="$env_dir/bin/python"
for f in warpgran/*.py; do
    m=$(basename "$f" .py); [ "$m" = __main__ ] && continue  # the command line itself, run below
    [ "$m" = __init__ ] && m=warpgran || m=warpgran.$m
    "$p" -c "import $m" || { echo "gpu_env_check: import $m fails on the device's packages"; exit 1; }
done
out=$(mktemp -d)
"$p" -m warpgran run scenes/hopper_small.toml --replicas 1 --slots 1 --time-limit 0 --out "$out/r.h5" > /dev/null
for cmd in "-m warpgran.cli lab --help" "tools/bench_engine.py --help" "tools/paper_run.py --help" \
           "tools/work_precision.py --help" "tools/bench_protocol.py --help" \
           "tools/profile_gpu.py --help"; do
    "$p" $cmd > /dev/null || { echo "gpu_env_check: python $cmd fails on the device's packages"; exit 1; }
done
sweep=""
if [ -f .dev/pyd-dask/dask.tar.xz ]; then  # the sweep's Dask bundle (tools/gpu_sweepdeps.sh), as gpu_scaling.sh uses it
    mkdir -p "$out/dask" && tar xJf .dev/pyd-dask/dask.tar.xz -C "$out/dask"
    PYTHONPATH=$PWD/.dev/pyd:$out/dask:$PWD "$p" tools/bench_sweep.py --scene scenes/hopper_small.toml --workers 2 \
        --fill-seeds 2 --shard-seeds 1 --out "$out/sweep.json" > "$out/sweep.log" 2>&1 \
        || { tail -5 "$out/sweep.log"; echo "gpu_env_check: the sweep fails with .dev/pyd-dask"; exit 1; }
    sweep="; a two-worker sweep runs with .dev/pyd-dask"
fi
rm -rf "$out"
echo "gpu_env_check: every module imports and the small scene runs with the device's packages ($("$p" -V))$sweep"
