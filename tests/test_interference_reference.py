"""The wrappers reproduce a recorded reference bit for bit (see tests/data/interference_reference.py).

Every observation, label, type and info key of the reference traces (each
type, each schedule, same-step, next-step and disabled autoreset, single and
vector wrappers) must come out exactly as the engine gave them when the
reference was recorded, so that results already produced reproduce.
"""

from __future__ import annotations

import importlib.util
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

_SCRIPT = Path(__file__).parent / "data" / "interference_reference.py"
_spec = importlib.util.spec_from_file_location("interference_reference", _SCRIPT)
assert _spec is not None and _spec.loader is not None
reference = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(reference)

TRACES = reference.traces()


@pytest.fixture(scope="module")
def recorded():
    with np.load(reference.PATH) as data:
        return {name: data[name] for name in data.files}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _paths(arrays: dict[str, np.ndarray], name: str) -> dict[str, tuple[np.ndarray, list]]:
    """Each path's values and origin (events and row counts) from a trace's arrays."""
    layout = json.loads(str(arrays[f"{name}|layout"]))
    out = {}
    for path, (group, offset, rows, origin) in layout["paths"].items():
        out[path] = (arrays[f"{name}|{group}"][offset : offset + rows], layout["origins"][origin])
    return out


def test_the_reference_covers_every_trace(recorded):
    assert {key.split("|")[0] for key in recorded} == set(TRACES)


@pytest.mark.parametrize("name", list(TRACES))
def test_wrappers_reproduce_the_reference(name, recorded):
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*CartPole-v0 is out of date")
        now = TRACES[name]().arrays(name)
    expected, got = _paths(recorded, name), _paths(now, name)
    assert sorted(got) == sorted(expected), "the info keys differ"
    for path, (want, origin) in expected.items():
        value, where = got[path]
        assert where == origin, f"{path}: appears in other events"
        assert value.dtype == want.dtype, f"{path}: dtype {value.dtype}, expected {want.dtype}"
        assert np.array_equal(value, want, equal_nan=value.dtype.kind == "f"), f"{path}: values differ"
    assert set(now) == {key for key in recorded if key.startswith(f"{name}|")}
