"""The clog-unclog protocol on the small hopper scene (CPU): settle, open, clog, vibrate, unclog or censor."""

from pathlib import Path

import numpy as np
import pytest

from warpgran.cli import main
from warpgran.io import read_results
from warpgran.protocol import run_replicas
from warpgran.scene import load_scene

SMALL = Path(__file__).parents[1] / "scenes" / "hopper_small.toml"


@pytest.mark.slow
def test_small_hopper_clogs_and_strong_vibration_unclogs(tmp_path, capsys):
    out = tmp_path / "results.h5"
    assert main(["run", str(SMALL), "--replicas", "3", "--gamma", "14", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    res = read_results(out)
    rep = res["replicas"]
    assert rep["gamma"].size >= 2  # rejected clogs (too few grains left) are not rows
    scene = load_scene(SMALL)
    assert (rep["grains_left"] >= scene.protocol.min_grains).all()
    assert (rep["arch_size"] >= 2).all()
    unclogged = ~rep["censored"]
    assert unclogged.any()
    assert (rep["unclog_time"][unclogged] > 0).all() and (rep["unclog_time"][unclogged] < rep["t_max"][unclogged]).all()
    assert res["attrs"]["scene"] == SMALL.read_text()


@pytest.mark.slow
def test_short_t_max_censors():
    scene = load_scene(SMALL)
    scene = scene.model_copy(update={"protocol": scene.protocol.model_copy(update={"t_max_periods": 2.0})})
    res = run_replicas(scene, seeds=[1, 2], gamma=2.8, progress=None)
    done = [r for r in res if not r.get("rejected")]
    assert done and all(r["censored"] and np.isnan(r["unclog_time"]) for r in done)
