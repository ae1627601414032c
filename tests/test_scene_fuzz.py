"""The scene loader on hostile input (hypothesis): trees mutated from the shipped scenes and raw random text
either give a :class:`Scene` that obeys the scene rules or one :class:`ConfigError` of one line, and nothing
else (no TypeError, OverflowError, RecursionError, ...)."""

import json
import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from warpgran.errors import ConfigError
from warpgran.scene import Scene, load_scene, scene_from_text

SCENES = sorted((Path(__file__).parents[1] / "scenes").glob("*.toml"))
TREES = [tomllib.loads(p.read_text()) for p in SCENES]

# 1000 examples take about 5 s per test on 2 CPU cores; the slow variants run 10x more
FAST = settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# -- a TOML writer for the mutated trees (tables as [headers], the rest inline) -------------------------------

def toml_string(s: str) -> str:
    # JSON's escapes are TOML's basic-string escapes; non-ASCII stays raw (JSON would write a surrogate pair,
    # which TOML refuses), and DEL is the one control character JSON leaves raw and TOML does not allow
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_key(k) -> str:
    return toml_string(str(k))  # a quoted key is always valid, whatever the characters


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # 1e-05, 1e+308, 2.5: all TOML floats
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML for {type(v).__name__}")


def toml_text(tree: dict) -> str:
    lines = []

    def table(d, prefix):
        subtables = [(k, v) for k, v in d.items() if isinstance(v, dict)]
        lines.extend(f"{toml_key(k)} = {toml_value(v)}" for k, v in d.items() if not isinstance(v, dict))
        for k, v in subtables:
            lines.append("[" + ".".join(toml_key(x) for x in prefix + [k]) + "]")
            table(v, prefix + [k])

    table(tree, [])
    return "\n".join(lines) + "\n"


def test_writer_round_trips_the_shipped_scenes():
    for tree in TREES:
        assert tomllib.loads(toml_text(tree)) == tree
    odd = {"a": [float("nan")], "b": {"c": [{"d": -math.inf}], "e\n.f": "x\x7fy\u2028\U0001f600"}}
    back = tomllib.loads(toml_text(odd))
    assert math.isnan(back["a"][0]) and back["b"] == odd["b"]


# -- mutations ------------------------------------------------------------------------------------------------

scalars = st.one_of(
    st.text(max_size=12), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
    st.sampled_from([0, 0.0, -0.0, -1, -1.0, 1e308, -1e308, 10**30, -10**30, 2**63, 5e-324, 1e-300,
                     math.nan, math.inf, -math.inf, 3e-4, 0.004, 2.5e-4, 5e-5, 1e-4, "", "float64", "nan"]))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                      max_leaves=8)
new_keys = st.one_of(st.sampled_from(["text", "path", "widht", "outlet", "kn", "hopper", "numerics", "", "a.b"]),
                     st.text(max_size=8))


def nodes(tree, path=()):
    """Every (container, key) of the tree: dict keys and list indices, tables included."""
    items = tree.items() if isinstance(tree, dict) else enumerate(tree)
    for k, v in items:
        yield tree, k, path + (k,)
        if isinstance(v, (dict, list)):
            yield from nodes(v, path + (k,))


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# a positive number of any magnitude a float can hold (subnormal to near the maximum), log-uniform so that
# 1e-300 and 1e200 come as often as 1: type-valid input that only the checks that compute can refuse
magnitudes = st.builds(lambda m, e: m * 10.0 ** e, st.floats(1.0, 9.99), st.integers(-323, 307))


def mutate(draw, tree):
    where = list(nodes(tree))
    numbers = [n for n in where if is_number(n[0][n[1]])]
    op = draw(st.sampled_from(["value", "special", "negate", "magnitude", "magnitude", "delete", "add", "scalar",
                               "deeper", "list"]))
    if op in ("special", "negate", "magnitude") and numbers:
        parent, key, _ = draw(st.sampled_from(numbers))
    else:
        parent, key, _ = draw(st.sampled_from(where))
    old = parent[key]
    if op == "value":
        parent[key] = draw(values)
    elif op == "special":
        parent[key] = draw(st.sampled_from([math.nan, math.inf, -math.inf, 0, 0.0, -1.0, 1e308, 10**30, -10**30,
                                            1e200, 1e-200, 5e-324]))
    elif op == "negate" and is_number(old):
        parent[key] = -old
    elif op == "magnitude" and is_number(old):
        parent[key] = draw(magnitudes)
    elif op == "delete":
        del parent[key]
    elif op == "add":
        target = old if isinstance(old, dict) else parent
        if isinstance(target, dict):
            target[draw(new_keys)] = draw(values)
        else:
            target.append(draw(values))
    elif op == "scalar":
        parent[key] = draw(scalars)
    elif op == "deeper":
        parent[key] = {draw(new_keys): old}
    elif op == "list":
        parent[key] = [old]


@st.composite
def mutated_scene_texts(draw):
    tree = json.loads(json.dumps(draw(st.sampled_from(TREES))))  # a deep copy (the scenes hold no nan)
    for _ in range(draw(st.sampled_from([1, 1, 2, 3, 4]))):
        if tree:
            mutate(draw, tree)
    return toml_text(tree)


# TOML-ish tokens, so that random text reaches past the first character of the parser
tokens = st.sampled_from(["[hopper]", "[numerics]", "[materials.grain_grain]", "name", "width", "outlet", "dt",
                          "kn", " = ", "=", "1", "-1.0", "4.2", "nan", "inf", "1e308", '"x"', "true", "[", "]",
                          "{", "}", ",", ".", "\n", "#", "'", '"""', " ", "\t", "\r\n", "\\", "9" * 40])
raw_texts = st.one_of(
    st.text(max_size=200),
    st.binary(max_size=200).map(lambda b: b.decode("utf-8", errors="replace")),
    st.lists(tokens, max_size=60).map("".join),
    st.builds(lambda t, extra: t + extra, st.sampled_from([p.read_text() for p in SCENES]), st.text(max_size=40)),
)


def check(text: str):
    """The loader's contract: a Scene that obeys the scene rules, or one ConfigError of one line."""
    try:
        scene = scene_from_text(text, path="fuzz.toml")
    except ConfigError as e:
        msg = str(e)
        assert "\n" not in msg and "\r" not in msg and msg.startswith("fuzz.toml: "), msg
        return
    assert isinstance(scene, Scene) and scene.text == text

    def finite(v):
        if isinstance(v, float):
            assert math.isfinite(v)
        elif isinstance(v, (list, tuple)):
            for x in v:
                finite(x)
        elif isinstance(v, dict):
            for x in v.values():
                finite(x)

    finite(scene.model_dump())
    assert scene.numerics.precision in ("float32", "float64", "mixed")
    steps = 1.0 / (scene.vibration.frequency * scene.numerics.dt)
    assert steps >= 2 - 1e-9 and abs(steps - 2 * round(steps / 2)) <= 1e-9 * steps
    assert scene.hopper.outlet + 2 * scene.hopper.wall_diameter < scene.hopper.width
    assert max(scene.vibration.amplitude(g) for g in scene.vibration.gamma) < scene.numerics.skin


def test_shipped_scenes_pass_the_check():
    for p in SCENES:
        check(p.read_text())


@FAST
@given(mutated_scene_texts())
def test_mutated_scenes(text):
    check(text)


@FAST
@given(raw_texts)
def test_raw_text(text):
    check(text)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_load_scene_on_random_bytes(tmp_path_factory, data):
    path = tmp_path_factory.getbasetemp() / "fuzz.toml"
    path.write_bytes(data)
    try:
        load_scene(path)
    except ConfigError as e:
        assert "\n" not in str(e)


@pytest.mark.slow
@SLOW
@given(mutated_scene_texts())
def test_mutated_scenes_long(text):
    check(text)


@pytest.mark.slow
@SLOW
@given(raw_texts)
def test_raw_text_long(text):
    check(text)
