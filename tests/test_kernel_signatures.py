"""Every Warp kernel of warpgran has a signature that tells the truth (MuJoCo Warp's convention, checked the way
its kernel analyzer checks it: by reading the kernels' Python source).

What counts as *written*: a parameter (or, for a ``wp.struct`` parameter, one of its fields) is written by a
function when it is the root of the target of an assignment or augmented assignment (``a[i] = ...``,
``a[i] += ...``, ``s.f[i] = ...``), the first argument of a ``wp.atomic_*`` call, or an argument that a
``@wp.func`` helper writes (helpers are found through the kernel's closure, as Warp finds them, and analysed
the same way, helpers of helpers included). Local aliases (``a = p``, ``a = p.field``) are followed.

The rules, for every kernel and every helper it calls:

1. nothing named ``*_in`` is written: neither such a parameter nor a field of such a struct (a struct passed
   as input is read only, every field of it; an array of it that must be written goes among the outputs
   alone, under an output name, e.g. the step kernel's ``f_next``);
2. every written parameter has an output name: it ends in ``_out`` (written, and possibly also read: an
   update in place such as the contact histories, a flag or a counter) or in ``_next`` (a buffer prepared
   for the next step); and parameters come inputs first, outputs last: no parameter without an output name
   after one with it. A kernel that takes the model's arrays (``ModelArrays``) takes them first.
3. at its launch sites, ``inputs=`` holds exactly the kernel's inputs and ``outputs=`` exactly its outputs:
   ``len(inputs)`` is the index of the first output parameter and ``len(inputs) + len(outputs)`` the number
   of parameters. This is checked at run time, not by reading the launch calls: ``wp.launch`` is wrapped while
   :func:`exercise` runs every launcher of the package on small models of the test configs (half and full
   lists, moving walls, planes, friction), and every launch of a warpgran kernel is recorded.

The kernels are discovered by reading the package's source for ``@wp.kernel`` definitions; each must be
launched by :func:`exercise` (so a new kernel cannot escape the check without a test failing). The checker
itself is tested on deliberately bad source (:func:`test_the_checker_reports_bad_kernels`).
"""

import ast
import dataclasses
import inspect
import pathlib
import textwrap

import pytest
import warp as wp

import warpgran as wg

PACKAGE = pathlib.Path(wg.__file__).parent
OUTPUT_SUFFIXES = ("_out", "_next")


def is_output(name: str) -> bool:
    return name.endswith(OUTPUT_SUFFIXES)


# -- the checker -------------------------------------------------------------------------------------------------

@dataclasses.dataclass
class Signature:
    """A function's parameters in order, its parameter annotations' names, and what it writes: parameter ->
    the set of its fields written (None: the parameter itself, an array)."""

    name: str
    params: list
    annotations: dict
    written: dict
    helpers: list  # the Signatures of the helpers it calls


def _root(expr):
    """(name, first field) of ``a``, ``a[i]``, ``a.f``, ``a.f[i][0]`` ...; None if not rooted in a name."""
    fields = []
    while isinstance(expr, (ast.Subscript, ast.Attribute)):
        if isinstance(expr, ast.Attribute):
            fields.append(expr.attr)
        expr = expr.value
    if not isinstance(expr, ast.Name):
        return None
    return expr.id, (fields[-1] if fields else None)


def _targets(node):
    for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
        yield from (t.elts if isinstance(t, (ast.Tuple, ast.List)) else [t])


def analyze(fn: ast.FunctionDef, resolve) -> Signature:
    """The :class:`Signature` of ``fn``; ``resolve(name)`` gives the Signature of the helper called ``name``
    (or None for anything that is not a warpgran ``@wp.func``)."""
    params = [a.arg for a in fn.args.args]
    annotations = {a.arg: _annotation_name(a.annotation) for a in fn.args.args}
    alias = {p: (p, None) for p in params}
    changed = True
    while changed:  # local names bound to a parameter or a field of one (no subscript: an array, not a value)
        changed = False
        for node in ast.walk(fn):
            if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
                if isinstance(node.value, (ast.Name, ast.Attribute)):
                    r = _root(node.value)
                    name = node.targets[0].id
                    if r and r[0] in alias and name not in alias:
                        base, field = alias[r[0]]
                        alias[name] = (base, field if field is not None else r[1])
                        changed = True
    written: dict = {}
    helpers = []

    def mark(expr, helper_field=None):
        r = _root(expr)
        if r is None or r[0] not in alias:
            return
        base, field = alias[r[0]]
        for f in (field, r[1], helper_field):
            if f is not None:
                break
        written.setdefault(base, set()).add(f)

    for node in ast.walk(fn):
        if isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign)):
            for t in _targets(node):
                if isinstance(t, (ast.Subscript, ast.Attribute)):
                    mark(t)
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
            if name is None:
                continue
            if name.startswith("atomic_") and node.args:
                mark(node.args[0])
                continue
            helper = resolve(name) if isinstance(func, ast.Name) else None
            if helper is None:
                continue
            helpers.append(helper)
            bound = list(zip(helper.params, node.args)) + [(k.arg, k.value) for k in node.keywords]
            for param, arg in bound:
                for f in helper.written.get(param, ()):
                    mark(arg, f)
    return Signature(fn.name, params, annotations, written, helpers)


def _annotation_name(node):
    if node is None:
        return None
    r = _root(node) if not isinstance(node, ast.Call) else None
    return r[0] if r else ast.unparse(node)


def problems(sig: Signature, *, kernel: bool = True, seen=None) -> list[str]:
    """The rules 1 and 2 of the module docstring broken by ``sig`` and by the helpers it calls."""
    seen = set() if seen is None else seen
    out = []
    for param, fields in sig.written.items():
        what = ", ".join(param if f is None else f"{param}.{f}" for f in sorted(fields, key=str))
        if param.endswith("_in"):
            out.append(f"{sig.name}: writes {what}, an input (*_in)")
        elif not is_output(param):
            out.append(f"{sig.name}: writes {what}, but {param} is not named as an output (*_out, *_next)")
    inputs = [k for k, p in enumerate(sig.params) if not is_output(p)]
    outputs = [k for k, p in enumerate(sig.params) if is_output(p)]
    if inputs and outputs and max(inputs) > min(outputs):
        out.append(f"{sig.name}: input {sig.params[max(inputs)]} comes after output {sig.params[min(outputs)]} "
                   "(inputs first, outputs last)")
    if kernel:
        model = [k for k, p in enumerate(sig.params) if sig.annotations[p] == "ModelArrays"]
        if model and model != [0]:
            out.append(f"{sig.name}: the model's arrays ({sig.params[model[0]]}) must be the first parameter")
    for helper in sig.helpers:
        if helper.name not in seen:
            seen.add(helper.name)
            out += problems(helper, kernel=False, seen=seen)
    return out


def launch_problems(name: str, params: list, inputs: int, outputs: int) -> list[str]:
    """Rule 3 for one launch of kernel ``name`` (parameter names ``params``) with ``inputs`` and ``outputs``
    arguments."""
    first_output = next((k for k, p in enumerate(params) if is_output(p)), len(params))
    out = []
    if inputs + outputs != len(params):
        out.append(f"{name}: launched with {inputs} + {outputs} arguments for {len(params)} parameters")
    if inputs != first_output:
        where = f"{params[first_output]} (parameter {first_output})" if first_output < len(params) else "none"
        out.append(f"{name}: launched with {inputs} inputs=, but its first output is {where}: outputs= must hold "
                   "exactly the output parameters")
    return out


# -- the package's kernels ---------------------------------------------------------------------------------------

def _is_kernel_decorator(node) -> bool:
    node = node.func if isinstance(node, ast.Call) else node
    return isinstance(node, ast.Attribute) and node.attr == "kernel" and _root(node.value) == ("wp", None)


def package_kernels() -> list[str]:
    """``module.function`` of every ``@wp.kernel`` definition in the package's source."""
    found = []
    for path in sorted(PACKAGE.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef) and any(_is_kernel_decorator(d) for d in node.decorator_list):
                found.append(f"{path.stem}.{node.name}")
    return found


def _function_def(py_func) -> ast.FunctionDef:
    tree = ast.parse(textwrap.dedent(inspect.getsource(py_func)))
    return next(n for n in tree.body if isinstance(n, ast.FunctionDef))


def _warpgran_helper(value):
    """The Python function of a warpgran ``@wp.func`` (a Warp Function object), else None."""
    func = getattr(value, "func", None)
    if hasattr(value, "adj") and inspect.isfunction(func) and func.__module__.startswith("warpgran"):
        return func
    return None


def signature_of(py_func, cache=None) -> Signature:
    """The :class:`Signature` of a kernel's or helper's Python function, its helpers resolved through its
    closure and globals."""
    cache = {} if cache is None else cache
    if py_func in cache:
        return cache[py_func]
    scope = inspect.getclosurevars(py_func)
    names = {**scope.globals, **scope.nonlocals}

    def resolve(name):
        helper = _warpgran_helper(names.get(name))
        return signature_of(helper, cache) if helper is not None else None

    cache[py_func] = sig = analyze(_function_def(py_func), resolve)
    return sig


def exercise():
    """Run every launcher of the package once on small models (half and full list, float64, moving walls,
    planes, friction): the simulator's setup, captured and eager steps and list rebuilds, the recorded eager
    path, the watch's check and stop, the events and the force launcher."""
    from conftest import random_batch

    from warpgran.contact import compute_forces
    from warpgran.events import WorldIndex, count_below, remove_below, world_kinetic_energy
    from warpgran.guards import WorldWatch

    for pair_list in ("half", "full"):
        model = random_batch(0, "float64", pair_list=pair_list)
        sim = wg.Simulator(model, dt=1e-4, skin=0.05, graph_steps=4)
        watch = WorldWatch(sim, dt_crit=1e-3)
        sim.run(7)  # the setup, one captured chunk of 4 steps, 2 eager steps
        watch.check()
        index = WorldIndex(model)
        r = model.world_count
        energy, active = wp.zeros(r, dtype=wp.float64), wp.zeros(r, dtype=wp.int32)
        world_kinetic_energy(model, sim.state, sim.control, index, energy=energy, active_count=active)
        count_below(model, sim.state, sim.control, y_line=1.0, count=wp.zeros(r, dtype=wp.int32))
        remove_below(model, sim.state, sim.control, sim.neighbors, y_exit=1.0, exits=wp.zeros(r, dtype=wp.int32))
        compute_forces(model, sim.state, sim.control, sim.neighbors, t=sim.time, dt=sim.dt, update_history=False)
        watch.stop([0])
        wg.Simulator(model, dt=1e-4, skin=0.05, graph=False).run(3)  # the recorded eager path
    # a lab model: waveforms and the walls' cost accumulators (warpgran.walls)
    from warpgran.waveforms import Waveform, WaveformKind

    lab = random_batch(0, "float64", waveforms=("sine",))
    sim = wg.Simulator(lab, dt=1e-4, skin=0.05, graph_steps=4)
    sim.control.set_waveform(0, Waveform("s", WaveformKind.SINE, {"amplitude": 0.001, "frequency": 10.0}),
                             start_step=0)
    sim.run(7)
    compute_forces(lab, sim.state, sim.control, sim.neighbors, t=sim.time, dt=sim.dt, update_history=False)
    # the fill's overlap rule (warpgran.hopper.random_fills)
    from warpgran.hopper import HopperGeometry, random_fills

    random_fills(HopperGeometry(width=12.0, outlet=4.2), 200, [1, 2], y_range=(10.0, 30.0))


@pytest.fixture(scope="module")
def launched():
    """``module.function`` -> (kernel objects, {(inputs, outputs)} of their launches) while :func:`exercise`
    runs."""
    records: dict = {}
    original = wp.launch
    signature = inspect.signature(original)

    def recording_launch(*args, **kwargs):
        bound = signature.bind(*args, **kwargs)
        kernel = bound.arguments["kernel"]
        module = getattr(kernel.func, "__module__", "")
        if module.startswith("warpgran"):
            key = f"{module.rsplit('.', 1)[-1]}.{kernel.func.__name__}"
            kernels, splits = records.setdefault(key, ([], set()))
            if not any(k is kernel for k in kernels):
                kernels.append(kernel)
            splits.add((len(bound.arguments.get("inputs", ())), len(bound.arguments.get("outputs", ()))))
        return original(*args, **kwargs)

    wp.launch = recording_launch
    try:
        exercise()
    finally:
        wp.launch = original
    return records


KERNELS = package_kernels()


def test_the_package_has_the_kernels_the_checker_expects():
    # the discovery reads the source: a sanity floor, so that a broken scan cannot pass everything vacuously
    for name in ("integrate.step_kernel", "contact.contact_force_kernel", "neighbors.build_lists",
                 "events.below", "guards.grain_health", "walls.tabulate_wall_motion", "simulate._advance_clock"):
        assert name in KERNELS


def test_every_kernel_is_launched_by_the_exercise(launched):
    missing = sorted(set(KERNELS) - set(launched))
    assert not missing, f"kernels never launched by exercise() (add their launchers to it): {missing}"


@pytest.mark.parametrize("name", KERNELS)
def test_kernel_signature_tells_the_truth(name, launched):
    """Rules 1 and 2 for the kernel and every helper it calls, on its source."""
    kernel = launched[name][0][0]
    assert problems(signature_of(kernel.func)) == []


@pytest.mark.parametrize("name", KERNELS)
def test_launches_pass_inputs_and_outputs_as_declared(name, launched):
    """Rule 3 at every launch of the kernel during the exercise."""
    kernels, splits = launched[name]
    for kernel in kernels:
        params = [a.label for a in kernel.adj.args]
        for inputs, outputs in sorted(splits):
            assert launch_problems(name, params, inputs, outputs) == []


def test_the_step_kernel_writes_what_its_names_say(launched):
    """The two kernels issue 13 item 5 was about, in detail: the step kernel writes nothing of ``state_in`` (the
    half list's next accumulators are ``f_next``, ``torque_next``) and the list build nothing of the old lists."""
    step = signature_of(launched["integrate.step_kernel"][0][0].func)
    assert step.params == ["m", "control", "state_in", "wall_motion", "motion_row", "dt", "kicks", "update", "skin",
                           "neighbors_out", "state_out", "f_next", "torque_next", "world_rebuild_out",
                           "rebuild_any_out", "wall_work_out"]
    assert "state_in" not in step.written and "control" not in step.written
    assert step.written["f_next"] == {None} and step.written["state_out"] >= {"x", "v", "omega", "f", "torque"}
    assert step.written["neighbors_out"] >= {"index", "history", "deep_overlap", "pass_through"}
    build = signature_of(launched["neighbors.build_lists"][0][0].func)
    assert len(build.params) == 15 and "neighbors_in" not in build.written
    below = signature_of(launched["events.below"][0][0].func)
    assert below.written["grain_active_out"] == {None}


# -- the checker can fail --------------------------------------------------------------------------------------

BAD = '''
def bad_kernel(state_in: StateArrays, m: ModelArrays, x_in: wp.array(dtype=float), count_out: wp.array(dtype=int),
               flags: wp.array(dtype=int), k: int):
    i = wp.tid()
    x_in[i] = 0.0
    f = state_in.f
    f[i] = 0.0
    wp.atomic_add(flags, 0, 1)
    count_out[i] += k
    helper(i, state_in)
'''

HELPER = '''
def helper(i: int, state_out: StateArrays):
    state_out.torque[i] = 0.0
'''

GOOD = '''
def good_kernel(m: ModelArrays, state_in: StateArrays, k: int, x_out: wp.array(dtype=float),
                f_next: wp.array(dtype=float), flags_out: wp.array(dtype=int), state_out: StateArrays):
    i = wp.tid()
    x_out[i] = state_in.x[i]
    f = f_next
    f[i] = 0.0
    wp.atomic_add(flags_out, 0, k)
    helper(i, state_out)
'''


def _sig(source, helpers=()):
    table = {h.name: h for h in helpers}
    return analyze(ast.parse(source).body[0], table.get)


def test_the_checker_reports_bad_kernels():
    helper = _sig(HELPER)
    assert helper.written == {"state_out": {"torque"}} and problems(helper, kernel=False) == []
    found = "\n".join(problems(_sig(BAD, [helper])))
    assert "writes x_in, an input" in found
    assert "writes state_in.f, state_in.torque, an input" in found  # through an alias and through the helper
    assert "writes flags, but flags is not named as an output" in found
    assert "input k comes after output count_out" in found
    assert "the model's arrays (m) must be the first parameter" in found
    assert problems(_sig(GOOD, [helper])) == []


def test_the_checker_reports_a_wrong_launch_split():
    params = ["m", "state_in", "dt", "state_out", "flags_out"]
    assert launch_problems("k", params, 3, 2) == []
    assert "first output is state_out" in "\n".join(launch_problems("k", params, 2, 3))  # an input in outputs=
    assert "first output is state_out" in "\n".join(launch_problems("k", params, 4, 1))  # an output in inputs=
    assert "3 + 1 arguments for 5" in "\n".join(launch_problems("k", params, 3, 1))


def test_the_checker_reads_the_package_kernels_as_written():
    """A spot check that the checker sees the package's writes (so a pass is not vacuous): the contact kernel
    updates the histories through its helper and accumulates into f_out."""
    from warpgran.contact import make_contact_force_kernel

    features = wg.Features(precision=wg.Precision.FLOAT64, friction=True, tangential_damping=False,
                           moving_walls=True, wall_particles=True, planes=True, half_list=True)
    sig = signature_of(make_contact_force_kernel(features).func)
    assert sig.written["neighbors_out"] >= {"index", "history", "plane_history", "plane_touch", "deep_overlap"}
    assert sig.written["f_out"] == {None} and sig.written["torque_out"] == {None}
    assert sig.written["wall_work_out"] == {None}  # the walls' work (written only with Features.wall_costs)
    assert sorted(sig.written) == ["f_out", "neighbors_out", "torque_out", "wall_work_out"]
