"""The resilbench speed suite (issue #8): one command, a table, a JSON file.

    python -m benchmarks.run                      # throughput, profile, attacks, main job
    python -m benchmarks.run --parts throughput   # just one part (comma-separated list)
    python -m benchmarks.run --grid               # the full CartPole-v0 grid as well (over 2 hours on 2 cores)
    python -m benchmarks.run --grid --grid-agents dqn,dqn-cf,ciq   # a subset, extrapolated to the grid
    python -m benchmarks.run --quick              # tiny sizes: checks that everything runs

Parts:

- ``throughput``: env-steps/s of the real training loop for dqn and ciq with 1, 8,
  32 and 64 seeds batched, stable-baselines3 DQN on the matched workload, and a
  minimal batched loop (the machine's ceiling), measured in interleaved rounds;
- ``profile``: where the training loop's time goes (env, interference, model, replay, harness);
- ``attacks``: FGSM and PGD cost per step over 1 and 64 envs;
- ``main-job``: wall time and peak memory of ``resilbench run`` with its defaults;
- ``grid`` (``--grid``): every Agents-I agent x {gaussian, fgsm, blackout, frozen} x 10 seeds;
- ``pixels`` (not a default part: about 25 minutes): pixel CartPole's renderers side by side, a profile of
  its training step, and the full protocol cut to ``--pixel-fraction`` (``benchmarks/pixels.py``);
- ``scaling`` (not a default part: about 20 minutes): throughput and memory against seeds, frame-stack length
  and image size, with a plot (``benchmarks/scaling.py``).

Each target of the issue is checked and printed with its margin; see docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
from collections.abc import Callable, Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

from benchmarks import context

RESULTS_DIR = Path(__file__).resolve().parent / "results"
PARTS = ("throughput", "profile", "attacks", "main-job", "grid", "pixels", "scaling")
DEFAULT_PARTS = ("throughput", "profile", "attacks", "main-job")

#: issue #18's targets (issue #8's, met on 2026-12-13, were 2x, 30x and 45 minutes)
ONE_SEED_VS_SB3 = 2.5
SIXTY_FOUR_SEEDS_VS_SB3 = 40.0
GRID_MAX_S = 20 * 60
GRID_MAX_RSS_MB = 4 * 1024
OUTSIDE_MAX_SHARE = 0.10


def say(*parts: Any) -> None:
    print(*parts, flush=True)


# ----------------------------------------------------------------------------- parts


def _isolated(fn: Callable[..., dict[str, Any]], *fn_args: Any) -> dict[str, Any]:
    """``fn(*fn_args)`` in a fresh process: no measurement inherits another's memory, caches or threads."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(fn, *fn_args).result()


def part_throughput(args: argparse.Namespace) -> dict[str, Any]:
    """Interleaved rounds: every configuration once per round, each in a fresh process, so load changes
    hit all of them alike and none runs in memory another one left behind."""
    from benchmarks import ceiling, sb3_baseline, throughput

    runs: list[tuple[str, Callable[..., dict[str, Any]], tuple[Any, ...]]] = []
    if sb3_baseline.available():
        runs.append(("sb3-dqn/1", sb3_baseline.sb3_throughput, (args.steps,)))
    else:
        say("stable-baselines3 is not installed (pip install -e '.[bench]'): no baseline ratio")
    for agent in args.agents:
        for n in args.seeds:
            runs.append((f"{agent}/{n}", throughput.harness_throughput, (agent, n, args.steps)))
    for n in args.ceiling_seeds:
        runs.append((f"minimal-dqn/{n}", ceiling.minimal_throughput, (n, args.steps)))
    samples: dict[str, list[dict[str, Any]]] = {name: [] for name, _, _ in runs}
    for r in range(args.repeats):
        for name, fn, fn_args in runs:
            result = _isolated(fn, *fn_args)
            samples[name].append(result)
            say(f"  round {r + 1}/{args.repeats} {name:>16}: {result['env_steps_per_s']:9.0f} env-steps/s")
    rows = []
    for name, results in samples.items():
        rates = [x["env_steps_per_s"] for x in results]
        per_round = ("seconds", "env_steps_per_s", "env_steps_per_s_whole_run")
        rows.append({**{k: v for k, v in results[0].items() if k not in per_round},
                     "env_steps_per_s": statistics.median(rates), "min": min(rates), "max": max(rates),
                     "samples": rates,
                     "env_steps_per_s_whole_run": statistics.median(x["env_steps_per_s_whole_run"] for x in results)})
    return {"steps_per_seed": args.steps, "repeats": args.repeats, "rows": rows}


def part_profile(args: argparse.Namespace) -> dict[str, Any]:
    from benchmarks.profile_harness import profile_training

    out = []
    for agent in args.agents:
        for n in (args.seeds[0], args.seeds[-1]):
            cprofile = str(args.work_dir / f"profile-{agent}-{n}.prof") if args.cprofile else None
            out.append(profile_training(agent, n, args.steps, cprofile=cprofile))
            say(f"  profiled {agent}/{n}: {100 * out[-1]['outside_share']:.1f}% outside env and model")
    return {"runs": out}


def part_attacks(args: argparse.Namespace) -> dict[str, Any]:
    from benchmarks.attack_cost import attack_cost

    out = []
    for attack in ("fgsm-v0", "pgd-v0"):  # the ids the recorded attack costs were measured with
        for agent in args.agents:
            for n in (1, args.seeds[-1]):
                out.append(attack_cost(attack, agent, n, args.attack_steps))
                say(f"  {attack} {agent}/{n}: {out[-1]['attack_us_per_step']:.0f} us per step")
    return {"runs": out}


def part_main_job(args: argparse.Namespace) -> dict[str, Any]:
    from benchmarks.protocol_runs import main_job

    result = main_job(args.work_dir, protocol=args.protocol, seeds=args.main_job_seeds)
    say(f"  {result['command']}: {result['wall_s']:.1f} s, {result['peak_rss_mb']:.0f} MB (exit {result['returncode']})")
    return result


def part_grid(args: argparse.Namespace) -> dict[str, Any]:
    from benchmarks import protocol_runs

    progress = args.work_dir / "grid-progress.jsonl"

    def on_cell(cell: dict[str, Any]) -> None:
        say(f"  {cell['agent']:>9} x {cell['interference']:<9} {cell['wall_s']:7.1f} s {cell['peak_rss_mb']:6.0f} MB"
            + ("" if cell["returncode"] == 0 else f"  FAILED (exit {cell['returncode']}, see {args.work_dir / cell['log']})"))
        with open(progress, "a", encoding="utf-8") as f:
            f.write(json.dumps(cell) + "\n")

    say(f"  grid progress: {progress}")
    result = protocol_runs.grid(args.work_dir, agents=args.grid_agents, types=args.grid_types,
                                seeds=args.grid_seeds, protocol=args.protocol, jobs=args.grid_jobs,
                                per_cell=args.grid_per_cell, on_cell=on_cell)
    full = set(args.grid_agents) >= set(protocol_runs.GRID_AGENTS) and set(args.grid_types) >= set(protocol_runs.GRID_TYPES)
    if not full:
        # over all agents, for the types that were run (one command per agent unless per cell)
        kinds = args.grid_types if args.grid_per_cell else [",".join(args.grid_types)]
        result["extrapolated"] = protocol_runs.extrapolate(
            [c for c in result["cells"] if c["returncode"] == 0], types=kinds, jobs=args.grid_jobs)
    return result


def part_pixels(args: argparse.Namespace) -> dict[str, Any]:
    from benchmarks import pixels

    return pixels.part(args)


def part_scaling(args: argparse.Namespace) -> dict[str, Any]:
    from benchmarks import scaling

    result = scaling.part(args)
    if args.scaling_plot is not None:
        result["plot"] = str(scaling.plot(result, args.scaling_plot))
        say(f"  plot: {result['plot']}")
    return result


RUNNERS: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {
    "throughput": part_throughput, "profile": part_profile, "attacks": part_attacks,
    "main-job": part_main_job, "grid": part_grid, "pixels": part_pixels, "scaling": part_scaling,
}


# ----------------------------------------------------------------------------- targets and tables


def _row(throughput: dict[str, Any], agent: str, seeds: int) -> dict[str, Any] | None:
    return next((r for r in throughput["rows"] if r["agent"] == agent and r["seeds"] == seeds), None)


def vs_sb3(throughput: dict[str, Any], row: dict[str, Any]) -> float | None:
    """``row``'s rate over stable-baselines3's: the median of the ratios within each round, where both
    ran minutes apart under about the same load (the ratio of medians without per-round samples)."""
    base = _row(throughput, "sb3-dqn", 1)
    if base is None:
        return None
    if "samples" in row and "samples" in base and len(row["samples"]) == len(base["samples"]):
        return statistics.median(a / b for a, b in zip(row["samples"], base["samples"]))
    return row["env_steps_per_s"] / base["env_steps_per_s"]


def check_targets(results: dict[str, Any]) -> list[dict[str, Any]]:
    """Each of the issue's targets that this run measured: value, threshold, met, and by how much."""
    from benchmarks.protocol_runs import GRID_TYPES

    checks = []

    def check(name: str, value: float | None, threshold: float, higher_is_better: bool, unit: str) -> None:
        if value is None:
            return
        met = value >= threshold if higher_is_better else value <= threshold
        checks.append({"target": name, "value": value, "threshold": threshold, "unit": unit, "met": met,
                       "ratio_to_threshold": value / threshold})

    if "throughput" in results:
        t = results["throughput"]
        one, many = _row(t, "dqn", 1), _row(t, "dqn", 64)
        if one is not None:
            check("dqn, 1 seed vs stable-baselines3 DQN", vs_sb3(t, one), ONE_SEED_VS_SB3, True, "x")
        if many is not None:
            check("dqn, 64 seeds batched vs one stable-baselines3 DQN seed", vs_sb3(t, many), SIXTY_FOUR_SEEDS_VS_SB3, True, "x")
    if "profile" in results:
        for run in results["profile"]["runs"]:
            check(f"time outside env stepping and model passes, {run['agent']}/{run['seeds']}",
                  run["outside_share"], OUTSIDE_MAX_SHARE, False, "share")
            check(f"harness bookkeeping alone, {run['agent']}/{run['seeds']}",
                  run["bookkeeping_share"], OUTSIDE_MAX_SHARE, False, "share")
    if "grid" in results:
        g = results["grid"]
        e = g.get("extrapolated")
        complete = e is None or not e["missing_types"] and set(e["types"]) >= set(GRID_TYPES)
        wall = g["wall_s"] if e is None else e["estimated_wall_s"]
        label = "full grid wall time" if complete else f"grid wall time over {', '.join(e['types'])} only"
        check(label + ("" if e is None else " (extrapolated)"), wall, GRID_MAX_S, False, "s")
        check("grid peak memory", g["peak_rss_mb"], GRID_MAX_RSS_MB, False, "MB")
    return checks


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    cells = [[str(h) for h in headers]] + [[str(c) for c in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]

    def line(row: list[str]) -> str:
        return "  ".join(c.rjust(w) for c, w in zip(row, widths))

    return "\n".join([line(cells[0]), "  ".join("-" * w for w in widths), *map(line, cells[1:])])


def report(results: dict[str, Any]) -> str:
    out = []
    ctx = results["context"]
    out.append(f"{ctx['created']}  {ctx['cpu']} x {ctx['cpu_count']}  load before {ctx['load_before']} "
               f"after {ctx.get('load_after')}  commit {ctx['git_commit']}")
    if "throughput" in results:
        t = results["throughput"]
        rows = [[r["agent"], r["seeds"], f"{r['env_steps_per_s']:,.0f}", f"{r['min']:,.0f}-{r['max']:,.0f}",
                 f"{r['env_steps_per_s'] / r['seeds']:,.0f}", "-" if (x := vs_sb3(t, r)) is None else f"{x:.1f}x"]
                for r in t["rows"]]
        out += ["", f"Training throughput ({t['steps_per_seed']} env steps per seed, median of {t['repeats']})",
                table(["agent", "seeds", "env-steps/s", "range", "per seed", "vs sb3 (per round)"], rows)]
    if "profile" in results:
        runs = results["profile"]["runs"]
        names = list(runs[0]["parts"])
        rows = [[runs[0]["parts"][n]["label"], *(f"{100 * r['parts'][n]['share']:.1f}%" for r in runs)] for n in names]
        rows.append(["outside env and model passes", *(f"{100 * r['outside_share']:.1f}%" for r in runs)])
        rows.append(["us per lockstep step", *(f"{1e6 * r['seconds'] / r['steps_per_seed']:.0f}" for r in runs)])
        out += ["", "Where training time goes", table(["part", *(f"{r['agent']}/{r['seeds']}" for r in runs)], rows)]
    if "attacks" in results:
        rows = [[r["attack"], r["agent"], r["envs"], f"{r['step_us_clean']:.0f}", f"{r['attack_us_per_step']:.0f}",
                 f"{r['attack_us_per_frame']:.0f}"] for r in results["attacks"]["runs"]]
        out += ["", "Attack cost (every frame attacked)",
                table(["attack", "agent", "envs", "clean step us", "attack us/step", "attack us/frame"], rows)]
    for key in ("main-job", "grid"):
        if key not in results:
            continue
        r = results[key]
        if key == "main-job":
            phases = ", ".join(f"{k} {v:.1f} s" for k, v in r.get("phases_s", {}).items())
            out += ["", f"Main job: {r['command']}: {r['wall_s']:.1f} s wall, peak RSS {r['peak_rss_mb']:.0f} MB "
                    f"(exit {r['returncode']}); {phases}"]
        else:
            rows = [[c["agent"], c["interference"], f"{c['wall_s']:.0f}", f"{c['peak_rss_mb']:.0f}", c["returncode"],
                     *(f"{c.get('phases_s', {}).get(p, float('nan')):.0f}" for p in ("train", "periodic_eval", "test_conditions", "clever_q"))]
                    for c in r["cells"]]
            out += ["", f"Grid ({r['seeds']} seeds per cell, {r['jobs']} at a time): {r['wall_s'] / 60:.1f} min wall, "
                    f"peak RSS {r['peak_rss_mb']:.0f} MB ({r['peak_rss_note']})",
                    table(["agent", "type", "wall s", "RSS MB", "exit", "train s", "periodic eval s", "test s", "clever-q s"], rows)]
            if "extrapolated" in r:
                e = r["extrapolated"]
                out.append(f"Extrapolated to {e['cells']} cells ({', '.join(e['types'])}) from {e['measured_cells']} "
                           f"measured: {e['estimated_wall_s'] / 60:.1f} min ({e['basis']})"
                           + (f"; no successful cell of {', '.join(e['missing_types'])}" if e["missing_types"] else ""))
    if "pixels" in results:
        from benchmarks import pixels

        out += pixels.report(results["pixels"], table)
    if "scaling" in results:
        from benchmarks import scaling

        out += scaling.report(results["scaling"], table)
    if results["targets"]:
        if results["settings"]["quick"]:
            out += ["", "(--quick: tiny sizes, so these checks mean nothing)"]
        rows = [[c["target"], f"{c['value']:.3g} {c['unit']}", f"{c['threshold']:g} {c['unit']}",
                 "met" if c["met"] else "MISSED", f"{c['ratio_to_threshold']:.2f}"] for c in results["targets"]]
        out += ["", "Targets", table(["target", "measured", "threshold", "", "measured/threshold"], rows)]
    return "\n".join(out)


# ----------------------------------------------------------------------------- command line


def _list(kind: Callable[[str], Any]) -> Callable[[str], list[Any]]:
    return lambda text: [kind(x.strip()) for x in text.split(",") if x.strip()]


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    from benchmarks.protocol_runs import GRID_AGENTS, GRID_SEEDS, GRID_TYPES

    p = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 2)[2])
    p.add_argument("--parts", type=_list(str), default=None, help=f"comma-separated, from {', '.join(PARTS)}")
    p.add_argument("--grid", action="store_true", help="add the CartPole-v0 grid (long)")
    p.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke test (numbers mean nothing)")
    p.add_argument("--steps", type=int, default=2000, help="env steps per seed for throughput and profile")
    p.add_argument("--repeats", type=int, default=3, help="interleaved rounds of the throughput part")
    p.add_argument("--agents", type=_list(str), default=["dqn", "ciq"], help="agents of the throughput, profile and attack parts")
    p.add_argument("--seeds", type=_list(int), default=[1, 8, 32, 64], help="batch sizes (seeds) of the throughput part")
    p.add_argument("--ceiling-seeds", type=_list(int), default=[1, 8, 64], help="batch sizes of the minimal loop")
    p.add_argument("--attack-steps", type=int, default=300, help="env steps per attack measurement")
    p.add_argument("--protocol", default="ciq-aaai22-v1", help="protocol of the main job and the grid")
    p.add_argument("--main-job-seeds", type=int, default=None, help="seeds of the main job (default: the protocol's)")
    p.add_argument("--grid-agents", type=_list(str), default=list(GRID_AGENTS))
    p.add_argument("--grid-types", type=_list(str), default=list(GRID_TYPES))
    p.add_argument("--grid-seeds", type=int, default=GRID_SEEDS)
    p.add_argument("--grid-jobs", type=int, default=os.cpu_count() or 1,
                   help="grid commands run at the same time (default: one per CPU core)")
    p.add_argument("--grid-per-cell", action="store_true",
                   help="one resilbench run per (agent, type) cell, instead of one per agent with its types batched")
    p.add_argument("--pixel-envs", type=_list(int), default=[1, 64], help="envs of the pixel render part")
    p.add_argument("--pixel-render-frames", type=int, default=640, help="frames per pixel-cartpole-v0 render sample "
                   "(the batched renderer gets 20 times as many)")
    p.add_argument("--pixel-difference-steps", type=int, default=200, help="steps of the v0-v1 frame comparison")
    p.add_argument("--pixel-replay-steps", type=int, default=4000, help="transitions of the pixel replay memory check")
    p.add_argument("--pixel-seeds", type=int, default=3, help="seeds of the pixel profile and protocol runs")
    p.add_argument("--pixel-profile-steps", type=int, default=200, help="env steps per seed of the pixel profile "
                   "(the first 100 left out)")
    p.add_argument("--pixel-fraction", type=float, default=0.1, help="share of the protocol's training and test "
                   "episodes the pixel protocol runs play (0: skip them)")
    p.add_argument("--pixel-protocol", default="ciq-aaai22-v2", help="protocol of the pixel protocol runs")
    p.add_argument("--scaling-axes", type=_list(str), default=["seeds", "frame-stack", "image-size"],
                   help="axes of the scaling part")
    p.add_argument("--scaling-seeds", type=_list(int), default=[1, 4, 16, 64, 256], help="seeds of the seeds axis")
    p.add_argument("--scaling-frame-stacks", type=_list(int), default=[1, 2, 4, 8, 16], help="M of the frame-stack axis")
    p.add_argument("--scaling-image-sizes", type=_list(int), default=[32, 48, 64, 84, 128],
                   help="S of the image-size axis (S x S frames)")
    p.add_argument("--scaling-steps", type=int, default=1000, help="env steps per seed of a CartPole scaling point")
    p.add_argument("--scaling-warmup", type=int, default=300, help="steps left out of a CartPole scaling point's rate")
    p.add_argument("--scaling-pixel-steps", type=int, default=200, help="env steps per seed of an image-size point "
                   "(the first half left out, gradient steps from a quarter on)")
    p.add_argument("--scaling-pixel-seeds", type=int, default=4, help="seeds (and envs) of an image-size point")
    p.add_argument("--scaling-plot", type=Path, default=None, help="draw the scaling plot here (.svg or .png)")
    p.add_argument("--cprofile", action="store_true", help="also write a cProfile of each profiled run")
    p.add_argument("--work-dir", type=Path, default=None, help="where runs, logs and profiles go (default: a new temp dir)")
    p.add_argument("--out", type=Path, default=None, help=f"JSON file to write (default: {RESULTS_DIR.name}/<date>.json)")
    args = p.parse_args(argv)
    if args.parts is None:
        args.parts = list(DEFAULT_PARTS) + (["grid"] if args.grid else [])
    elif args.grid and "grid" not in args.parts:
        args.parts.append("grid")
    from benchmarks.scaling import AXES

    if unknown := sorted(set(args.scaling_axes) - set(AXES)):
        p.error(f"unknown scaling axis(es) {', '.join(unknown)}; choose from {', '.join(AXES)}")
    unknown = sorted(set(args.parts) - set(PARTS))
    if unknown:
        p.error(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    if args.quick:
        args.steps, args.repeats, args.attack_steps = 150, 1, 5
        args.seeds, args.ceiling_seeds, args.agents = [1, 2], [2], args.agents[:1]
        args.protocol, args.main_job_seeds, args.grid_seeds = "smoke-v1", 1, 2
        args.pixel_envs, args.pixel_render_frames, args.pixel_difference_steps = [2], 4, 3
        args.pixel_seeds, args.pixel_profile_steps, args.pixel_fraction = 1, 8, 0.0
        args.pixel_replay_steps = 20
        args.scaling_seeds, args.scaling_frame_stacks, args.scaling_image_sizes = [1, 2], [1, 2], [32]
        args.scaling_steps, args.scaling_warmup, args.scaling_pixel_steps, args.scaling_pixel_seeds = 120, 20, 8, 1
        if args.grid_agents == list(GRID_AGENTS):
            args.grid_agents, args.grid_types = ["dqn"], ["blackout"]
    return args


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    from benchmarks.protocol_runs import new_work_dir

    args = parse_args(argv)
    args.work_dir = new_work_dir(args.work_dir)
    settings = {k: v for k, v in vars(args).items() if k not in ("work_dir", "out", "scaling_plot")}  # local paths: not results
    results: dict[str, Any] = {"kind": "resilbench-benchmarks", "context": context.machine_context(), "settings": settings}
    say(f"work dir: {args.work_dir}")
    for part in PARTS:
        if part in args.parts:
            say(f"[{part}]")
            results[part] = RUNNERS[part](args)
    results["context"]["load_after"] = context.load()
    results["targets"] = check_targets(results)
    out = args.out or RESULTS_DIR / f"{datetime.now():%Y-%m-%d_%H%M%S}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    say("")
    say(report(results))
    say(f"\nwrote {out}")
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.exit(0)
