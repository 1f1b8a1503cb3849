"""``resilbench leaderboard verify --rerun K``: run seeds of leaderboard entries again and compare their numbers.

Digests show that nothing was edited after a run; only a re-run shows that a
run made the numbers. For ``K`` seeds drawn at random (reproducibly, from
``--seed``) among the entries of the given leaderboards, the seed is run
again, alone, from the request its result file records, and its record is
compared with the one the entry summarises:

- **exactly** (the default, ``rtol=0``): a seed trained alone gives the same
  numbers it gave in its batch, so on the same kind of machine, with the same
  code and library versions, the re-run's digest equals the record's;
- **within ``rtol``**: every number within that relative tolerance. Across
  machines even a last-bit difference in a float can flip a greedy action and
  change an episode completely, so a tolerance helps only for near misses; the
  line says whether the machine, the code or the library versions differ.
- **``ate_atol``**: the treatment effects (``ate``, ``ate_potential`` and the
  ``treatment`` block of each condition) within that absolute tolerance as
  well. Under a gradient attack they rest on counterfactual perturbations of
  clean frames, whose sign follows near-zero gradient components, and those
  differ in their last bits with the process's earlier work (docs/results.md,
  "verify"): 2.3e-4 to 5.6e-4 measured, every other number exact.

With ``cheapest``, ``K`` *entries* are drawn instead, and each re-runs its
cheapest seed: the one that trained for the fewest env steps (ties: the
lowest seed). That is the check CI runs on every commit
(``tests/test_leaderboard_reproduces.py``).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from resilbench.digests import NOT_DIGESTED, record_digest
from resilbench.errors import ResilbenchError
from resilbench.results import CorruptResultError, read_json, shorten


@dataclass
class Check:
    """One re-run seed: what it is, and how its numbers compared."""

    entry: str
    seed: int
    ok: bool
    outcome: str

    def __str__(self) -> str:
        return f"{'ok' if self.ok else 'FAILED'}: {self.entry}, seed {self.seed}: {self.outcome}"


def _entries(paths: list[str]) -> list[tuple[Path, dict[str, Any]]]:
    from resilbench.leaderboard import leaderboard_files

    return [(board_path, entry) for board_path in leaderboard_files(paths)
            for entry in read_json(board_path, schema="leaderboard")["entries"]]


def verify(paths: list[str], k: int, seed: int = 0, rtol: float = 0.0, progress: bool = False,
           cheapest: bool = False, ate_atol: float | None = None) -> list[Check]:
    """Re-run ``k`` randomly chosen seeds of the entries in the leaderboards at ``paths``; one :class:`Check` each.

    With ``cheapest``, ``k`` randomly chosen entries re-run their cheapest seed each (module docs).
    """
    if k < 1:
        raise ResilbenchError(f"--rerun takes a number of seeds >= 1, got {k}")
    if not (rtol >= 0.0 and math.isfinite(rtol)):
        raise ResilbenchError(f"--rtol must be a finite number >= 0, got {rtol}")
    if ate_atol is not None and not (ate_atol >= 0.0 and math.isfinite(ate_atol)):
        raise ResilbenchError(f"--ate-atol must be a finite number >= 0, got {ate_atol}")
    entries = _entries(paths)
    candidates = entries if cheapest else [(b, e, s) for b, e in entries for s in e["seeds"]]
    if not candidates:
        raise ResilbenchError(f"no leaderboard entries under {', '.join(paths)}")
    rng = np.random.default_rng(seed)
    chosen = rng.choice(len(candidates), size=min(k, len(candidates)), replace=False)
    return [rerun(*candidates[i], rtol=rtol, progress=progress, ate_atol=ate_atol) for i in sorted(chosen)]


def cheapest_seed(document: dict[str, Any]) -> int | None:
    """The finished seed of a result document that trained for the fewest env steps (ties: the lowest seed)."""
    finished = [r for r in document["runs"] if r["status"] == "ok" and r.get("train")]
    if not finished:
        return None
    return min(finished, key=lambda r: (r["train"]["env_steps"], r["seed"]))["seed"]


def rerun(board_path: Path, entry: dict[str, Any], seed: int | None = None, rtol: float = 0.0,
          progress: bool = False, ate_atol: float | None = None) -> Check:
    """Run ``seed`` of ``entry`` again from its result file's request; compare it with the recorded record.

    ``seed=None`` re-runs the entry's :func:`cheapest_seed`.
    """
    from resilbench.harness.request import RunRequest, resolve
    from resilbench.harness.run import run_benchmark
    from resilbench.results import machine

    name = f"{entry['agent']} under {entry['interference']} at {entry['level']:g} ({entry['protocol_id']})"
    source = board_path.parent / entry["provenance"]["result_file"]
    try:
        document = read_json(source, schema="results")
    except CorruptResultError as exc:
        return Check(name, -1 if seed is None else seed, False, f"cannot read its result file: {exc}")
    if seed is None:
        seed = cheapest_seed(document)
        if seed is None:
            return Check(name, -1, False, "its result file has no finished seed")
    old = next((r for r in document["runs"] if r["seed"] == seed), None)
    if old is None or old["status"] != "ok":
        return Check(name, seed, False, "its result file has no finished record of this seed")
    with tempfile.TemporaryDirectory(prefix="resilbench-verify-") as tmp:
        request = RunRequest(**document["request"], first_seed=seed, n_seeds=1, out_dir=tmp)
        try:
            resolved = resolve(request)
        except ResilbenchError as exc:
            return Check(name, seed, False, f"cannot run its request here: {exc}")
        if resolved.config_hash != document["config_hash"]:
            return Check(name, seed, False, "this resilbench makes another config of the recorded request "
                                            f"(hash {resolved.config_hash}, recorded {document['config_hash']})")
        new = run_benchmark(request, progress=progress, fresh=True).document["runs"][0]
    recorded_code = document["provenance"]["code_fingerprint"]["sha256"]
    notes = []
    if resolved.fingerprint["sha256"] != recorded_code:
        notes.append("other code than recorded")
    here, there = machine(), document["provenance"]["machine"]
    compared = [k for k in ("platform", "processor", "cpu", "cpu_capability", "torch", "numpy") if k in there]
    if any(here.get(k) != there[k] for k in compared):
        notes.append("another machine or library versions")
    note = f" ({'; '.join(notes)})" if notes else ""
    if record_digest(document["config_hash"], recorded_code, new) == old["digest"]:
        return Check(name, seed, True, f"reproduced exactly{note}")
    difference = first_difference(old, new, rtol, ate_atol=ate_atol)
    if difference is None:
        effects = "" if ate_atol is None else f", treatment effects within {ate_atol:g}"
        return Check(name, seed, True, f"reproduced within rtol {rtol:g}{effects}{note}")
    return Check(name, seed, False, f"differs at {difference}{note}")


#: a record's treatment-effect numbers (appendix C): ``--ate-atol`` is their absolute tolerance
EFFECT_KEYS = frozenset({"ate", "ate_potential", "treatment"})


def first_difference(old: Any, new: Any, rtol: float, path: str = "", ate_atol: float | None = None) -> str | None:
    """Where ``new`` first differs from ``old`` beyond ``rtol`` (``None``: nowhere); wall times are not compared.

    With ``ate_atol``, numbers at or under the :data:`EFFECT_KEYS` may also differ by that much (absolute).
    """
    return _difference(old, new, rtol, path, ate_atol, False)


def _difference(old: Any, new: Any, rtol: float, path: str, ate_atol: float | None, effect: bool) -> str | None:
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new)):
            if key in NOT_DIGESTED:
                continue
            if key not in old or key not in new:
                return f"{path}/{key} (only in one record)"
            found = _difference(old[key], new[key], rtol, f"{path}/{key}", ate_atol, effect or key in EFFECT_KEYS)
            if found is not None:
                return found
        return None
    if isinstance(old, list) and isinstance(new, list):
        if len(old) != len(new):
            return f"{path} ({len(old)} values recorded, {len(new)} now)"
        for i, (a, b) in enumerate(zip(old, new)):
            found = _difference(a, b, rtol, f"{path}[{i}]", ate_atol, effect)
            if found is not None:
                return found
        return None
    if isinstance(old, (int, float)) and isinstance(new, (int, float)) and not isinstance(old, bool):
        atol = ate_atol if effect and ate_atol is not None else 0.0
        if old == new or math.isclose(old, new, rel_tol=rtol, abs_tol=atol):
            return None
        return f"{path}: {old!r} recorded, {new!r} now"
    return None if old == new else f"{path}: {shorten(repr(old), 40)} recorded, {shorten(repr(new), 40)} now"
