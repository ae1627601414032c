"""tools/paper_report.py pools only runs of one ensemble: parts made with another reading, dt or precision are
refused with one line naming the keys (docs/paper_run.md's unstated choices are reported apart)."""

import importlib.util
from pathlib import Path

import pytest

from warpgran.scene import scene_from_text

ROOT = Path(__file__).resolve().parents[1]


def _report():
    spec = importlib.util.spec_from_file_location("paper_report", ROOT / "tools" / "paper_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(name, text, precision="float64"):
    return {"dir": name, "scene": scene_from_text(text), "attrs": {"precision": precision}}


def test_runs_of_other_readings_or_precision_are_not_pooled():
    report = _report()
    text = (ROOT / "scenes" / "hopper_paper.toml").read_text()
    base = _run("a", text)
    report.refuse_mixed_runs([base, _run("b", text)])  # one ensemble: pooled
    particle = text + '\n[readings]\nwall_mass = "particle"\n'  # the scene sets no [readings] table itself
    with pytest.raises(SystemExit, match=r"paper_report: b ran readings.wall_mass unlike a: runs of other readings"):
        report.refuse_mixed_runs([base, _run("b", particle)])
    with pytest.raises(SystemExit, match=r"b ran precision unlike a"):
        report.refuse_mixed_runs([base, _run("b", text, precision="mixed")])
