"""The README's main job (``warpgran settle``) end to end, and its HDF5 file."""

import numpy as np
import pytest

from warpgran.cli import main
from warpgran.io import read_settle


def test_settle_job_writes_a_readable_file(tmp_path, capsys):
    out = tmp_path / "settle.h5"
    code = main(["settle", "--worlds", "2", "--grains", "30", "--width", "8", "--max-time", "15",
                 "--ke-per-grain", "1e-3", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "wrote" in printed and "settled" in printed
    res = read_settle(out)
    assert res["x"].shape == (60, 2)
    assert res["kinetic_energy"].shape[1] == 2 and res["kinetic_energy"].shape[0] == res["time"].shape[0]
    assert res["attrs"]["warp_version"] == "1.19.0"
    # grains rest inside the hopper, above the closed outlet
    assert (res["x"][:, 0] > 0.0).all() and (res["x"][:, 0] < 8.0).all() and (res["x"][:, 1] > 0.0).all()
    # the kinetic energy fell by orders of magnitude from its peak during the fall
    ke = res["kinetic_energy"].max(axis=1)
    assert ke[-1] / 30 < 1e-3 < 1e-2 * ke.max() / 30


def test_a_killed_run_leaves_a_readable_file(tmp_path):
    import warpgran as wg
    from warpgran.io import SettleWriter

    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.paper_grain_contact())
    b = wg.ModelBuilder(materials=mats, world_count=2)
    b.add_grains(world=[0, 1], positions=[[1, 1], [1, 1]], radii=0.5)
    model = b.finalize("cpu")
    path = tmp_path / "killed.h5"
    writer = SettleWriter(path, model=model, dt=1e-4, interval=0.0)
    assert read_settle(path)["time"].shape == (0,)  # the skeleton is there from the start
    writer.append(0.5, np.array([1.0, 2.0]))
    writer.append(1.0, np.array([0.5, 0.25]))
    # no finish() and no close(): read it while the writer is still open, as after a crash
    res = read_settle(path)
    assert "x" not in res
    np.testing.assert_array_equal(res["time"], [0.5, 1.0])
    np.testing.assert_array_equal(res["kinetic_energy"], [[1.0, 2.0], [0.5, 0.25]])
    writer.close()
    # an existing file is refused unless the caller says overwrite
    with pytest.raises(wg.ConfigError, match="the file exists; pass --overwrite"):
        SettleWriter(path, model=model, dt=1e-4)
    np.testing.assert_array_equal(read_settle(path)["time"], [0.5, 1.0])


@pytest.mark.parametrize("argv,match", [(["settle", "--worlds", "0"], "must be an integer >= 1"),
                                         (["settle", "--dt", "-1"], "must be a finite number > 0"),
                                         (["run", "scenes/hopper_small.toml", "--replicas", "2", "--fill-seeds",
                                           "3"], "not allowed with argument"),
                                         (["run", "scenes/hopper_small.toml", "--fill-seeds", "0"],
                                          "must be an integer >= 1")])
def test_bad_arguments_are_refused(argv, match, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and len(err.strip().splitlines()) == 1
