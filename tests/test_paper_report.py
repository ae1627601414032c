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


def _light_run(folder: Path, seeds, rows):
    """A run folder as paper_run leaves it: a light copy of a small-scene results file with a pool of ``seeds``
    and the replica ``rows`` (test_io's), and an empty run.log."""
    from test_io import _row, _state

    from warpgran.io import ResultsWriter, write_light_copy

    folder.mkdir()
    whole = folder / "results.h5"
    with ResultsWriter(whole, attrs={"scene": (ROOT / "scenes" / "hopper_small.toml").read_text(),
                                     "precision": "float64", "steps_per_period": 1000}) as w:
        first = w.add_pool([_state(s) for s in seeds], outlet_width=4.2)
        for k, r in enumerate(rows):
            w.add_replica(angles=[170.0], **_row(pool_state=first + k, seed=seeds[k], **r))
    write_light_copy(whole, folder / "results_light.h5")
    (folder / "run.log").write_text("")


def test_the_report_counts_failed_replicas_as_censored_and_refuses_a_seed_in_two_runs(tmp_path, monkeypatch):
    """Two runs: events at 1 and 3 (t_max 5), a failed replica last sound at 2 and one censored at 5. The
    Kaplan-Meier restricted mean up to analyze's horizon (the smallest t_max, 5) is 1 + 2 (3/4) + 2 (3/8) = 3.25,
    the failed one counted at risk to 2; a second report over runs sharing a fill seed is refused."""
    import json
    import sys

    report = _report()
    _light_run(tmp_path / "a", [1, 2], [dict(unclog_time=1.0, t_max=5.0), dict(unclog_time=3.0, t_max=5.0)])
    _light_run(tmp_path / "b", [3, 4], [dict(unclog_time=float("nan"), failed=True, healthy_until=2.0, t_max=5.0),
                                        dict(unclog_time=float("nan"), censored=True, t_max=5.0)])
    out = tmp_path / "report.json"
    argv = ["paper_report.py", str(tmp_path / "a"), str(tmp_path / "b"), "--device", "test", "--gamma", "14",
            "--out", str(out), "--figure", str(tmp_path / "ccdf.png")]
    monkeypatch.setattr(sys, "argv", argv)
    assert report.main() == 0
    rec = json.loads(out.read_text())
    rec = rec[-1] if isinstance(rec, list) else rec
    assert rec["replicas"] == 4 and rec["failed_censored_at_last_sound_look"] == 1
    assert rec["restricted_horizon_periods"] == 5.0 and rec["restricted_mean_periods"] == pytest.approx(3.25)
    _light_run(tmp_path / "c", [2, 5], [dict(unclog_time=1.0, t_max=5.0), dict(unclog_time=2.0, t_max=5.0)])
    monkeypatch.setattr(sys, "argv", [*argv[:2], str(tmp_path / "c"), *argv[3:]])
    with pytest.raises(Exception, match="fill seed 2|twice"):
        report.main()
