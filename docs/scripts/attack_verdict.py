"""Budget curves of one agent under several attacks on the same trained members, and the verdict tables over agents.

``measure`` trains ``--seeds`` members of ``--agent`` once, as ``resilbench run
--agent AGENT --interference TRAIN -i eps=EPS`` trains them (protocol
``ciq-aaai22-v2`` by default: 20% i.i.d. attack at that eps, stop at the target
or 400 episodes), then plays the protocol's test episodes per member on exactly
those networks:

- clean (p = 0);
- for every attack of ``--attacks``, every eps of ``--grid`` and every level of
  ``--levels`` (or, with ``--point ATTACK:LEVELS:GRID``, the levels and eps
  given per attack), with the episodes of condition ``budget/p=<p>``: the same
  reset seeds, schedule draws and agent streams at every eps and under every
  attack, and for every agent with the same seeds (paired evaluation);
- the learned adversary ``paad-v0`` at the training eps only (its directors are
  trained for that budget, ``train_steps`` env steps per member, every frame
  attacked, before its first episode);
- ``clean`` at every level of the plan: the episodes of ``budget/p=<p>`` played
  with no interference, so that "clean minus attacked" compares the same
  episodes (the clean point ``p=0.00`` above plays the protocol's clean test
  episodes, which are other episodes). ``--point clean:LEVELS:0`` plays only
  these.

The file is rewritten after every point, so a measurement stopped midway keeps
what it measured.

Each point keeps, per member, the mean return, AC-Rate, and the label
predictor's recall and false-positive rate (``harness/budget.py``'s
``point_result``), plus the seed's training outcome, so a seed whose training
failed is scored at the env's minimum return (the v2 rule).

``report`` prints, from several ``measure`` files, the mean return over seeds
with a 95% percentile bootstrap interval per agent, attack, level and eps, the
paired differences between the first agent and each other one (per seed,
shared seeds only) with bootstrap intervals, detection recall and FPR, each
agent's loss from its clean return, each attack's difference from ``pgd-v1``
at the same level and eps on the same members, and draws the curves as an SVG.

    python docs/scripts/attack_verdict.py measure --agent ciq --json ciq.json
    python docs/scripts/attack_verdict.py report ciq=ciq.json dqn=dqn.json matched=matched.json --svg curves.svg

(``ciq=a.json+b.json`` joins measurements of the same trained members made by separate processes.)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

SWITCH_ATTACKS = ("adaptive-pgd-v1", "evasion-v0", "worst-case-v0")


def measure(args: argparse.Namespace) -> None:
    import torch

    from resilbench.harness.budget import point_result
    from resilbench.harness.evaluate import evaluate
    from resilbench.harness.run import RunRequest, resolve
    from resilbench.harness.vector import VectorAdapter
    from resilbench.make import make_vector_env
    from resilbench.version import __version__

    torch.set_num_threads(1)
    request = RunRequest(env_id=args.env, agent_id=args.agent, interference_id=args.train,
                         test_interference_id="paad-v0", n_seeds=args.seeds, first_seed=args.seed,
                         interference_options={"eps": str(args.eps)}, protocol_id=args.protocol)
    cell = resolve(request)
    seeds, protocol, spec = cell.seeds, cell.protocol, cell.env
    predicts = cell.agent.predicts_labels
    episodes = args.episodes or protocol.test_episodes
    minimum = (spec.return_range or (None,))[0]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    out = {"args": vars(args) | {"json": Path(args.json).name},  # its name: where it was written is this machine's
           "agent": cell.agent.id, "seeds": seeds, "episodes": episodes,
           "made": {"version": __version__, "commit": commit, "machine": platform.platform(),
                    "cpus": os.cpu_count(), "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())},
           "points": {}, "seconds": {}}
    adapter = VectorAdapter([cell], seeds)
    started = time.perf_counter()
    logs = adapter.train(None, None)
    out["seconds"]["train"] = time.perf_counter() - started
    out["training"] = [{"seed": s, "failure": log.failure, "episodes": len(log.episode_returns),
                        "episodes_to_target": log.episodes_to_target, "env_steps": log.env_steps}
                       for s, log in zip(seeds, logs, strict=True)]
    failed = [log.failure is not None for log in logs]
    print(f"trained {cell.agent.id}: {out['seconds']['train']:.0f} s, "
          f"{sum(log.episodes_to_target is not None for log in logs)}/{len(seeds)} solved, {sum(failed)} failed",
          flush=True)

    def play(kind: str, level: float, eps: float, paad: bool = False) -> None:
        name = f"budget/p={level:.2f}" if level > 0 else "p=0.00"
        if kind == "clean":  # the level's episodes (reset seeds and agent draws), nothing interfered
            env = make_vector_env(spec.id, len(seeds), seeds=seeds, autoreset="disabled",
                                  env_options=cell.env_options)
        else:
            env = make_vector_env(spec.id, len(seeds), interference=kind, level=level, seeds=seeds,
                                  autoreset="disabled", env_options=cell.env_options, schedule="iid", eps=eps)
        started = time.perf_counter()
        try:
            if paad:
                adapter.directors.arm(adapter.agent, env)  # trains the directors on first use
            traces = evaluate(adapter.agent, env, seeds, name, episodes, spec.frame_stack, protocol.eval_seed_base,
                              env_id=spec.id)
        finally:
            env.close()
        points = [point_result(member, predicts, eps) for member in traces]
        for point, bad in zip(points, failed, strict=True):
            point["scored_return"] = float(minimum) if bad and minimum is not None else point["mean_return"]
            del point["episode_returns"]
        key = f"{kind}/p={level:.2f}/eps={eps:g}"
        out["points"][key] = points
        out["seconds"][key] = time.perf_counter() - started
        save(out, args.json)  # after every point: a long measurement stopped midway keeps what it measured
        mean = np.mean([p["scored_return"] for p in points])
        print(f"{key}: mean return {mean:.1f} ({out['seconds'][key]:.0f} s)", flush=True)

    plan = args.point or [f"{a}:{args.levels}:{args.grid}" for a in args.attacks.split(",")]
    if not all(item.startswith("clean:") for item in plan):
        play("pgd-v1", 0.0, args.eps)
        levels = dict.fromkeys(level for item in plan for level in item.split(":")[1].split(","))
        plan = [f"clean:{','.join(levels)}:0", *plan]
    for item in plan:
        kind, levels, grid = item.split(":")
        if not predicts and kind in SWITCH_ATTACKS:
            continue  # without a switch or a label predictor these search as pgd-v1 does
        for level in [float(x) for x in levels.split(",")]:
            for eps in [float(x) for x in grid.split(",")]:
                play(kind, level, eps)
    if not args.no_paad:
        started = time.perf_counter()
        for level in [float(x) for x in args.levels.split(",")]:
            play("paad-v0", level, args.eps, paad=True)
        log = adapter.directors.logs[0]
        out["directors"] = {"env_steps_per_member": log[0].env_steps,
                            "first_20_mean_return": float(np.mean([np.mean(g.episode_returns[:20]) for g in log])),
                            "last_20_mean_return": float(np.mean([np.mean(g.episode_returns[-20:]) for g in log])),
                            "options": cell.config["interference"]["test"]["options"]}
        out["seconds"]["paad (directors + episodes)"] = time.perf_counter() - started
    out["made"]["finished"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    save(out, args.json)
    print(f"wrote {args.json}")


def save(out: dict, path: str) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=1)
    os.replace(tmp, path)


def load(paths: str) -> dict:
    """One measurement, or several of the same agent and seeds joined (``a.json+b.json``): their points together.

    Joining is refused unless the files trained the same members (the same agent, seeds, protocol, training
    interference and eps, and the same training outcome per seed) and agree on every point both measured.
    """
    docs = []
    for path in paths.split("+"):
        with open(path) as handle:
            docs.append(json.load(handle))
    first = docs[0]
    same = ("agent", "seeds", "training")
    for other in docs[1:]:
        mine = {k: first[k] for k in same} | {k: first["args"][k] for k in ("train", "eps", "protocol", "env")}
        theirs = {k: other[k] for k in same} | {k: other["args"][k] for k in ("train", "eps", "protocol", "env")}
        if mine != theirs:
            raise SystemExit(f"{paths}: the files did not train the same members")
        if any(first["points"][k] != other["points"][k] for k in set(first["points"]) & set(other["points"])):
            raise SystemExit(f"{paths}: a point both files measured differs between them")
        first = first | {"points": first["points"] | other["points"]}
    return first


def scored(doc: dict, key: str) -> dict[int, float]:
    return {s: p["scored_return"] for s, p in zip(doc["seeds"], doc["points"][key], strict=True)}


def mean_of(doc: dict, key: str, field: str) -> float | None:
    values = [p[field] for p, t in zip(doc["points"][key], doc["training"], strict=True)
              if p[field] is not None and t["failure"] is None]
    return float(np.mean(values)) if values else None


def pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f}%"


def interval(values: list[float], signed: bool = False) -> str:
    from resilbench.metrics.intervals import mean_interval

    est = mean_interval(values, method="bootstrap", seed=0)
    f = "+.1f" if signed else ".1f"
    return f"{est.value:{f}} [{est.low:{f}}, {est.high:{f}}]"


def returns_cell(doc: dict, key: str, _base: dict) -> str | None:
    if key not in doc["points"]:
        return None
    return (f"{interval(list(scored(doc, key).values()))}, {pct(mean_of(doc, key, 'ac_rate'))}, "
            f"{pct(mean_of(doc, key, 'label_recall'))}, {pct(mean_of(doc, key, 'label_false_positive_rate'))}")


def versus_cell(doc: dict, key: str, base: dict) -> str | None:
    """The first agent minus this one, per shared seed; an agent without the attack is scored by its pgd-v1."""
    other_key = key if key in doc["points"] else "pgd-v1/" + key.split("/", 1)[1]
    if key not in base["points"] or other_key not in doc["points"]:
        return None
    mine, theirs = scored(base, key), scored(doc, other_key)
    shared = sorted(set(mine) & set(theirs))
    return f"{interval([mine[s] - theirs[s] for s in shared], signed=True)} (n={len(shared)})"


def loss_cell(doc: dict, key: str, _base: dict) -> str | None:
    """Clean minus attacked per seed: on the same episodes when the file has the level's clean point.

    Files without it (measured before it existed) compare with the protocol's clean test episodes, which are
    other episodes; the cell says so.
    """
    level = key.split("/")[1]
    paired = f"clean/{level}/eps=0"
    clean_key = paired if paired in doc["points"] else next((k for k in doc["points"] if "/p=0.00/" in k), None)
    if key not in doc["points"] or clean_key is None or key.startswith("clean/") or "/p=0.00/" in key:
        return None
    clean, attacked = scored(doc, clean_key), scored(doc, key)
    drops = [clean[s] - attacked[s] for s in clean]
    share = f"{100 * np.mean(drops) / np.mean(list(clean.values())):.0f}%"
    return f"{interval(drops, signed=True)}, {share}" + ("" if clean_key == paired else " (clean: other episodes)")


def beyond_pgd_cell(doc: dict, key: str, _base: dict) -> str | None:
    pgd_key = "pgd-v1/" + key.split("/", 1)[1]
    if key.startswith("pgd-v1/") or key not in doc["points"] or pgd_key not in doc["points"]:
        return None
    mine, pgd = scored(doc, key), scored(doc, pgd_key)
    diffs = [mine[s] - pgd[s] for s in mine]
    return f"{interval(diffs, signed=True)}, {sum(d < 0 for d in diffs)}/{len(diffs)}"


def report(args: argparse.Namespace) -> None:
    docs = [(spec.partition("=")[0], load(spec.partition("=")[2])) for spec in args.files]
    keys = list(dict.fromkeys(k for _, d in docs for k in d["points"]))
    (base_label, base), others = docs[0], docs[1:]
    tables = [
        (docs, returns_cell, "{}: return [95% CI], AC-Rate, recall, FPR", lambda key: True),
        (others, versus_cell, f"{base_label} - {{}} [95% CI]", lambda key: key in base["points"]),
        (docs, loss_cell, "{}: clean - attacked [95% CI], share of clean", lambda key: True),
        (docs, beyond_pgd_cell, "{}: attack - pgd-v1 [95% CI], seeds lower",
         lambda key: not key.startswith(("pgd-v1/", "clean/"))),
    ]
    for n, (columns, cell, title, shown) in enumerate(tables):
        print(("\n" if n else "") + "| attack / level / eps | "
              + " | ".join(title.format(label) for label, _ in columns) + " |")
        print("|---|" + "---|" * len(columns))
        for key in filter(shown, keys):
            print(f"| {key} | " + " | ".join(cell(doc, key, base) or "-" for _, doc in columns) + " |")
    if args.svg:
        draw(docs, args.svg)


def draw(docs: list[tuple[str, dict]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from resilbench.metrics.intervals import mean_interval

    levels = sorted({k.split("/")[1] for _, d in docs for k in d["points"] if k.split("/")[1] != "p=0.00"},
                    reverse=True)
    series = [(label, kind) for label, doc in docs
              for kind in dict.fromkeys(key.split("/")[0] for key in doc["points"]) if kind not in ("paad-v0", "clean")]
    colours = {s: f"C{i}" for i, s in enumerate(series)}  # one colour per agent and attack in every panel
    fig, axes = plt.subplots(1, len(levels), figsize=(5.5 * len(levels), 3.8), sharey=True)
    for ax, level in zip(np.atleast_1d(axes), levels, strict=True):
        for label, doc in docs:
            for kind in [k for (lab, k) in series if lab == label]:
                keys = [k for k in doc["points"] if k.startswith(f"{kind}/{level}/")]
                if not keys:
                    continue
                eps = [float(k.rsplit("=", 1)[1]) for k in keys]
                est = [mean_interval(list(scored(doc, k).values()), method="bootstrap", seed=0) for k in keys]
                colour = colours[label, kind]
                ax.plot(eps, [e.value for e in est], marker="o", label=f"{label}, {kind}", color=colour)
                ax.fill_between(eps, [e.low for e in est], [e.high for e in est], alpha=0.15, color=colour)
        ax.set_xscale("log")
        ax.set_xlabel("eps (calibrated std per dimension)")
        ax.set_title(f"{docs[0][1]['args']['env']}, {level} of steps attacked")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("mean return over seeds (95% bootstrap CI)")
    np.atleast_1d(axes)[-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, format="svg", metadata={"Date": None})
    print(f"\nwrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    m = sub.add_parser("measure")
    m.add_argument("--agent", default="dqn")
    m.add_argument("--env", default="cartpole-v0")
    m.add_argument("--train", default="fgsm-v0", help="training interference (20%% i.i.d. under the protocol)")
    m.add_argument("--eps", type=float, default=1.0, help="training eps, and the learned adversary's")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--seeds", type=int, default=10)
    m.add_argument("--attacks", default="pgd-v1,adaptive-pgd-v1,evasion-v0,worst-case-v0")
    m.add_argument("--grid", default="0.1,0.2,0.5,1")
    m.add_argument("--levels", default="1,0.2")
    m.add_argument("--point", action="append", metavar="ATTACK:LEVELS:GRID",
                   help="instead of --attacks x --levels x --grid: one attack at these levels and eps (repeatable), "
                        "e.g. evasion-v0:0.2:0.5,1")
    m.add_argument("--episodes", type=int, default=None, help="test episodes per member (protocol's by default)")
    m.add_argument("--no-paad", action="store_true")
    m.add_argument("--protocol", default="ciq-aaai22-v2")
    m.add_argument("--json", required=True)
    r = sub.add_parser("report")
    r.add_argument("files", nargs="+", metavar="LABEL=JSON[+JSON...]")
    r.add_argument("--svg", default=None)
    args = parser.parse_args()
    measure(args) if args.command == "measure" else report(args)


if __name__ == "__main__":
    main()
