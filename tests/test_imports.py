"""What needs no simulation imports without Warp: the statistics, the analysis of results files, the scene loader
and the command line's help."""

import subprocess
import sys


def test_the_analysis_and_the_help_load_no_warp():
    code = ("import sys, warpgran, warpgran.stats, warpgran.analyze, warpgran.io, warpgran.scene, warpgran.cli\n"
            "from warpgran import ConfigError\n"
            "assert 'warp' not in sys.modules, sorted(m for m in sys.modules if m.startswith('warp'))\n"
            "try:\n    warpgran.cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "assert 'warp' not in sys.modules\n"
            "import warpgran as wg\nwg.ModelBuilder\nassert 'warp' in sys.modules\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_public_names():
    import warpgran as wg

    assert set(wg.__all__) <= set(dir(wg))
    for name in wg.__all__:
        assert getattr(wg, name).__name__ == name


def test_the_neighbour_word_format_has_one_owner():
    """Only neighbors.py knows how a list entry encodes its partner and the touching flag; kernels use
    neighbors.list_funcs, host code NeighborList's methods."""
    import pathlib

    package = pathlib.Path(__file__).parents[1] / "warpgran"
    users = [p.name for p in package.glob("*.py") if p.name != "neighbors.py"
             and any(word in p.read_text() for word in ("PARTNER_MASK", "TOUCHING"))]
    assert users == []


def test_the_results_format_has_one_owner():
    """Only io.py opens an HDF5 file or names a group of one (docs/results.md): every other module of the package,
    and the tools, read and write results through warpgran.io's functions."""
    import pathlib

    root = pathlib.Path(__file__).parents[1]
    words = ("h5py", "open_results", "writer.file", '"replicas/', '"pool/', '"pool_rejected', '"checkpoint/',
             '"failures/', '"arch_series', "grain_offset", "angle_offset", ".attrs[", ".attrs.get(")
    sources = [p for p in (root / "warpgran").glob("*.py") if p.name != "io.py"] + list((root / "tools").glob("*.py"))
    users = {p.name: [w for w in words if w in p.read_text()] for p in sources}
    assert {name: found for name, found in users.items() if found} == {}
