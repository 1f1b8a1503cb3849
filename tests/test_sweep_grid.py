"""The grid format, the cells it groups into, the cost estimates and the local pool's retries (no training here)."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from resilbench.errors import ConfigError, UnknownIdError
from resilbench.sweep import load_grid, parse_grid, shipped_grids
from resilbench.sweep.costs import CostModel, Estimate, schedule
from resilbench.sweep.grid import option_text
from resilbench.sweep.local_pool import LocalPool, Task
from resilbench.sweep.plan import plan_cells


def grid(**top):
    blocks = top.pop("grid", [{"agents": ["dqn"], "interferences": ["blackout"]}])
    return parse_grid({"protocol": "smoke-v2", "seeds": 2, **top, "grid": blocks})


def test_a_grid_is_the_union_of_its_products_less_its_exclusions():
    g = grid(grid=[{"agents": ["dqn", {"id": "ciq", "options": {"lam": 0.5}}], "interferences": ["blackout", "gaussian"],
                    "levels": [0.1, 0.3], "test_interferences": ["same", "frozen"]},
                   {"agents": ["dqn"], "interferences": ["blackout"], "levels": [0.1]}],  # all inside the first
             exclude=[{"agent": "ciq-v0", "test_interference": "frozen"}, {"level": 0.3, "interference": "gaussian"}])
    assert len(g.points) == 2 * 2 * 2 * 2 - 4 - 3  # 16, less ciq's 4 frozen tests, less the 3 left at (0.3, gaussian)
    assert {p.agent.id for p in g.points} == {"dqn-v0", "ciq-v0"}  # bare names mean the latest version
    assert g.excluded == 7  # the second product's one point is a duplicate, kept once
    ciq = next(p for p in g.points if p.agent.id == "ciq-v0")
    assert ciq.request("smoke-v2", "out").agent_options == {"lam": "0.5"}


def test_option_values_reach_the_run_as_the_cli_text_for_them():
    assert option_text(0.5) == "0.5" and option_text(True) == "true" and option_text("bins3") == "bins3"
    assert option_text(["gaussian-v0", "fgsm-v0"]) == "['gaussian-v0', 'fgsm-v0']"


@pytest.mark.parametrize(("data", "message"), [
    ({"grid": [{"agents": ["dqn"]}]}, "needs interferences"),
    ({"grid": [{"agents": ["dqn"], "interferences": ["blackout"], "agnets": []}]}, "did you mean 'agents'"),
    ({"protocl": "x", "grid": [{"agents": ["dqn"], "interferences": ["blackout"]}]}, "did you mean 'protocol'"),
    ({"seeds": "10", "grid": [{"agents": ["dqn"], "interferences": ["blackout"]}]}, "seeds must be an integer"),
    ({"grid": [{"agents": ["dqn"], "interferences": ["blackout"], "levels": [1.5]}]}, "levels must be numbers"),
    ({"grid": [{"agents": ["dqn"], "interferences": ["blackout"]}], "exclude": [{"agent": "dqn"}]}, "is empty"),
    ({}, "at least one [[grid]]"),
])
def test_bad_grids_are_one_line_errors_that_say_where(data, message):
    with pytest.raises(ConfigError) as caught:
        parse_grid(data, where="g.toml")
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_unknown_ids_and_protocols_and_malformed_toml(tmp_path):
    with pytest.raises(UnknownIdError, match=r"\[\[grid\]\] 1: agents: unknown agent 'dqnn'; did you mean"):
        parse_grid({"grid": [{"agents": ["dqnn"], "interferences": ["blackout"]}]})
    with pytest.raises(UnknownIdError, match="unknown protocol"):
        parse_grid({"protocol": "smoke-v9", "grid": [{"agents": ["dqn"], "interferences": ["blackout"]}]})
    path = tmp_path / "bad.toml"
    path.write_text('protocol = "smoke-v2\n')
    with pytest.raises(ConfigError, match=r"bad.toml: not valid TOML: .*line 1"):
        load_grid(path)
    with pytest.raises(ConfigError, match="did you mean 'main-table'"):
        load_grid("main-tabel")


def test_runs_that_differ_in_type_level_or_test_share_a_cell_and_other_agents_do_not(tmp_path):
    g = grid(grid=[{"agents": ["dqn", "ddqn"], "interferences": ["blackout", "gaussian"], "levels": [0.1, 0.2],
                    "test_interferences": ["same", "blackout"]}])
    cells = plan_cells(g, str(tmp_path))
    # per agent: 2 types x 2 levels x 2 tests, less the (blackout, test blackout) spelling of (blackout, same)
    assert sorted((c.first.agent.id, len(c.runs)) for c in cells) == [("ddqn-v0", 6), ("dqn-v0", 6)]
    assert len({c.key for c in cells}) == 2
    g.max_runs_per_cell = 4
    assert sorted(len(c.runs) for c in plan_cells(g, str(tmp_path))) == [2, 2, 4, 4]
    other_seeds = grid(seeds=3, grid=[{"agents": ["dqn", "ddqn"], "interferences": ["blackout", "gaussian"],
                                      "levels": [0.1, 0.2], "test_interferences": ["same", "blackout"]}])
    assert not {c.key for c in cells} & {c.key for c in plan_cells(other_seeds, str(tmp_path))}


def test_every_shipped_grid_resolves_and_says_what_it_reproduces_and_what_it_costs(tmp_path):
    names = set(shipped_grids())
    assert {"main-table", "transfer", "train-test-levels", "ciq-mi", "markov", "structure-ablations",
            "whiteout-after-blackout"} <= names
    for name in sorted(names):
        g = load_grid(name)
        header = "\n".join(g.header)
        assert "Reproduces:" in header and "Wall time" in header, name
        assert g.protocol_id == "ciq-aaai22-v3", name
        assert plan_cells(g, str(tmp_path)), name


def test_estimates_come_from_measured_cells_and_are_scheduled_longest_first():
    model = CostModel([{"protocol": "v1", "env": "e", "agent": "a", "runs": 4, "seeds": 10, "wall_s": 400.0},
                       {"protocol": "v1", "env": "e", "agent": "b", "runs": 4, "seeds": 10, "wall_s": 200.0},
                       {"protocol": "v2", "env": "e", "agent": "a", "runs": 4, "seeds": 10, "wall_s": 800.0}],
                      [{"protocol": "v2", "env": "e", "agent": "c", "runs": 1, "seeds": 2, "wall_s": 3.0}])
    assert model.cell("v2", "e", "a", 20).seconds == pytest.approx(400.0)
    assert model.cell("v2", "e", "a", 20).basis == "measured"
    assert model.cell("v2", "e", "c", 4).basis == "history"
    scaled = model.cell("v2", "e", "b", 40)
    assert scaled.basis == "scaled from v1" and scaled.seconds == pytest.approx(400.0)  # b costs half of a, v2 = 2 v1
    assert model.cell("v2", "e", "z", 40).basis == "other agents"
    measured = [{"protocol": "v2", "env": "e", "agent": "a", "runs": 4, "seeds": 10, "wall_s": 400.0},
                {"protocol": "v2", "env": "e", "agent": "c", "runs": 4, "seeds": 10, "wall_s": 800.0}]
    speeds = [{"env": "e", "agent": a, "env_steps_per_s": s} for a, s in [("a", 1000.0), ("c", 300.0), ("z", 100.0)]]
    nearest = CostModel(measured, throughput=speeds).cell("v2", "e", "z", 40)
    # c (300 steps/s) is nearer z (100 steps/s) than a (1000 steps/s) is: z costs c's 20 s per seed run x 3
    assert nearest.basis == "throughput vs c" and nearest.seconds == pytest.approx(800.0 * 3)
    assert CostModel(measured).cell("v2", "e", "z", 40).basis == "other agents"  # no throughput known for z
    # a calibration pair (one small cell under both protocols) sets the ratio, and is no estimate of its own
    small = {"env": "e", "agent": "a", "runs": 1, "seeds": 10, "calibration": True}
    calibrated = CostModel([{"protocol": "v1", "env": "e", "agent": "b", "runs": 4, "seeds": 10, "wall_s": 200.0},
                            small | {"protocol": "v1", "cpu_s": 50.0}, small | {"protocol": "v2", "cpu_s": 75.0}])
    assert calibrated.cell("v2", "e", "b", 40).seconds == pytest.approx(200.0 * 1.5)
    assert calibrated.cell("v2", "e", "b", 40).basis == "scaled from v1"
    assert calibrated.cell("v2", "e", "a", 40).basis == "no measurement"  # a calibration cell is no estimate
    assert model.cell("v2", "other-env", "a", 40).seconds is None
    # a protocol that differs in its attack budgets only costs what its twin costs
    twins = CostModel([{"protocol": "ciq-aaai22-v2", "env": "e", "agent": "a", "runs": 4, "seeds": 10,
                        "wall_s": 400.0}])
    assert twins.cell("ciq-aaai22-v3", "e", "a", 20) == Estimate(200.0, "as ciq-aaai22-v2, measured")
    assert twins.cell("ciq-aaai22-v1", "e", "a", 20).basis == "no measurement", "v1 trains and tests otherwise"
    assert schedule([5, 4, 3], 2) == 7 and schedule([2, 2, 2, 2], 2) == 4 and schedule([], 2) == 0


def flaky_cell(payload, threads):
    """A pool target: dies (SIGKILL) in its first ``die`` attempts at a cell, then succeeds."""
    marks = Path(payload["dir"]) / f"{payload['key']}.attempts"
    with open(marks, "a") as f:
        f.write("x")
    if len(marks.read_text()) <= payload["die"]:
        os.kill(os.getpid(), signal.SIGKILL)
    return {"key": payload["key"], "status": "ok", "runs": [], "wall_s": 0.0, "threads": threads}


def test_a_dead_worker_is_retried_a_bounded_number_of_times_and_never_stops_the_others(tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    tasks = [Task(key, {"key": key, "die": die, "dir": str(tmp_path)}) for key, die in
             [("fine", 0), ("once", 1), ("always", 99)]]
    started, done = [], {}
    pool = LocalPool(workers=2, retries=2, target="test_sweep_grid:flaky_cell", prepare=None, log_dir=tmp_path)
    pool.run(tasks, lambda t: started.append(t.key), lambda t, outcome: done.setdefault(t.key, outcome))
    assert done["fine"]["status"] == "ok" and done["fine"]["threads"] >= 1
    assert done["once"]["status"] == "ok" and started.count("once") == 2
    assert done["always"]["status"] == "failed" and started.count("always") == 3
    assert "died in each of 3 attempts (last: killed by SIGKILL" in done["always"]["reason"]
    assert json.loads(json.dumps(done))  # outcomes are plain data
