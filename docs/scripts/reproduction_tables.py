"""The paper's tables, ours beside them, from a leaderboard and the result files its entries name.

    python docs/scripts/reproduction_tables.py ablations   # tables "tab:aba:2" and "tab:rbt1"
    python docs/scripts/reproduction_tables.py main         # table "tab:sp:41" for the agents on the board
    python docs/scripts/reproduction_tables.py table1       # Table 1 ("tab:table:1"): AC-Rate and CLEVER-Q
    python docs/scripts/reproduction_tables.py transfer     # tables "tab:transfer:DQN" and "tab:transfer:CIQ"
    python docs/scripts/reproduction_tables.py markov       # table "tab:markov" (Env1; --board for Env2)
    python docs/scripts/reproduction_tables.py adversarial  # trained under FGSM, tested under the worst case

Every number comes from the committed leaderboard
(``leaderboards/ciq-aaai22-v3/cartpole-v0.json`` by default, ``--board``) and
the per-seed records of its entries' result files; the paper's numbers are
typed in from its tables. A mean over the four interference types (the
paper's "average of Gaussian, adversarial, black-out and frozen frame") has a
percentile bootstrap interval that resamples the 10 seeds within each type
(``resilbench.metrics.intervals.bootstrap``, 2,000 resamples, seed 0). An agent
or cell without entries prints as "not run".
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "leaderboards" / "ciq-aaai22-v3" / "cartpole-v0.json"
TYPES = ("gaussian-v0", "fgsm-v0", "blackout-v0", "frozen-v0")
LEVELS = ("p=0.00", "p=0.10", "p=0.20", "p=0.30", "p=0.40", "p=0.50", "cosine")

#: table "tab:aba:2": return, CLEVER-Q, AC-Rate (%) at P = 20%, Env1
PAPER_ABLATIONS = {"ciq-v0": (195.1, 0.241, 97.3), "ciq-b1-v1": (152.1, 0.196, 78.2),
                   "ciq-b2-v0": (150.1, 0.182, 65.6), "ciq-b3-v0": (135.1, 0.142, 53.6)}
#: table "tab:rbt1": return / CLEVER-Q under Gaussian noise at P = 10%-40%
PAPER_RBT1 = {"dqn-cf-v0": ((192.8, 0.185), (147.7, 0.145), (131.4, 0.127), (88.2, 0.92)),
              "dqn-cf2h-v0": ((188.4, 0.180), (145.2, 0.141), (135.2, 0.131), (92.1, 0.97)),
              "ciq-v0": ((195.1, 0.221), (195.1, 0.235), (195.0, 0.232), (168.2, 0.186))}
#: table "tab:sp:41": return at 0-50% and under the cosine schedule, averaged over the four types
PAPER_MAIN = {"dqn-v0": (195.1, 115.0, 68.9, 32.3, 22.8, 19.1, 42.1), "ddqn-v0": (195.1, 123.4, 73.2, 59.4, 28.1, 22.8, 62.8),
              "ciq-v0": (195.1, 195.1, 195.1, 195.0, 168.2, 113.1, 195.0),
              "dqn-vae-v0": (195.1, 173.5, 141.3, 124.8, 86.5, 33.3, 101.2),
              "cevae-q-v0": (195.1, 154.4, 111.9, 94.8, 75.5, 48.3, 82.1)}
#: Table 1 ("tab:table:1"): AC-Rate (%) and CLEVER-Q of DQN and CIQ at P = 10%-30%, per type
PAPER_TABLE1 = {"gaussian-v0": {"dqn-v0": ((82.10, 0.176), (72.15, 0.130), (69.74, 0.109)),
                                "ciq-v0": ((99.61, 0.221), (98.52, 0.235), (98.12, 0.232))},
                "fgsm-v0": {"dqn-v0": ((62.23, 0.169), (9.68, 0.171), (1.22, 0.052)),
                            "ciq-v0": ((99.52, 0.248), (98.52, 0.236), (98.10, 0.230))}}
ABLATION_ROWS = ("ciq-v0", "ciq-b1-v1", "ciq-b2-v0", "ciq-b3-v0", "dqn-matched-v0")
#: tables "tab:transfer:DQN" and "tab:transfer:CIQ": return at P = 20%, rows the training type, columns the test type
PAPER_TRANSFER = {"dqn-v0": ((67.4, 38.4, 43.7, 52.1), (53.2, 42.5, 35.3, 44.2), (46.2, 27.4, 85.7, 50.3),
                             (62.3, 26.2, 45.9, 62.1)),
                  "ciq-v0": ((195.1, 165.2, 158.2, 167.8), (162.8, 195.0, 152.4, 162.5), (131.3, 121.1, 195.3, 145.7),
                             (161.6, 135.8, 147.1, 195.2))}
#: table "tab:markov": trained under 20% i.i.d. Gaussian noise, tested under the Markov schedule; Env1, Env2
PAPER_MARKOV = {"dqn-v0": (112.3, 9.4), "ciq-v0": (195.0, 12.1), "dqn-cf-v0": (181.4, 11.7),
                "dqn-sa-v0": (131.4, 9.1), "dvrlq-v0": (112.1, 11.5), "dqn-vae-v0": (163.7, 11.2),
                "cevae-q-v0": (155.6, 11.2)}


class Board:
    """The board's entries trained at 20% (keyed by agent, training and test type), with their result documents."""

    def __init__(self, path: Path) -> None:
        from resilbench.results import read_json

        self.path = path
        self.entries = {}
        for entry in read_json(path, schema="leaderboard")["entries"]:
            if entry["level"] == 0.2:
                self.entries[entry["agent"], entry["interference"], entry["test_interference"]] = entry
        self._documents: dict[str, dict[str, Any]] = {}

    def document(self, entry: dict[str, Any]) -> dict[str, Any]:
        from resilbench.results import read_json

        name = entry["provenance"]["result_file"]
        if name not in self._documents:
            self._documents[name] = read_json(self.path.parent / name, schema="results")
        return self._documents[name]

    def per_seed(self, agent: str, types: tuple[str, ...], pick: Any, returns: bool = False,
                 test: str | None = None) -> np.ndarray | None:
        """``(seeds, types)`` of ``pick(record)`` over every seed, trained under each of ``types``.

        Each run is tested under its training type, or under ``test`` when given (the transfer tables).

        A failed seed counts as the protocol's summary counts it: at its ``minimum_return`` for ``returns``, and
        as missing (NaN, left out of the means) for a metric it never measured.
        """
        columns = []
        for kind in types:
            entry = self.entries.get((agent, kind, test or kind))
            if entry is None:
                return None
            document = self.document(entry)
            failed = document["summary"]["minimum_return"] if returns else float("nan")
            runs = sorted(document["runs"], key=lambda r: r["seed"])
            columns.append([pick(r) if r["status"] == "ok" else failed for r in runs])
        return np.array(columns, dtype=np.float64).T


def mean_and_interval(values: np.ndarray) -> tuple[float, float, float]:
    """Mean over seeds and types, with the percentile bootstrap resampling seeds within each type."""
    from resilbench.metrics.intervals import bootstrap, percentile_interval

    boot = bootstrap(values, lambda r: np.nanmean(r, axis=(1, 2)), reps=2000, seed=0)
    low, high = percentile_interval(boot, 0.95)
    return float(np.nanmean(values)), low, high


def cell(values: np.ndarray | None, digits: int = 1) -> str:
    if values is None:
        return "not run"
    mean, low, high = mean_and_interval(values)
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def returns_at(condition: str):
    return lambda record: record["eval"][condition]["mean_return"]


def clever_q_at(condition: str, norm: str = "2"):
    """The seed's CLEVER-Q (``norm``) on the states it visited under ``condition`` (v2's per-condition score)."""
    def pick(record: dict[str, Any]) -> float:
        score = ((record["eval"][condition].get("clever_q") or {}).get(norm)) or {}
        return float("nan") if score.get("mean") is None else score["mean"]
    return pick


def ac_rate_at(condition: str, key: str = "ac_rate"):
    """AC-Rate over every step of ``condition`` (``ac_rate_interfered``: over its interfered steps alone)."""
    def pick(record: dict[str, Any]) -> float:
        value = record["eval"][condition].get(key)
        return float("nan") if value is None else value
    return pick


def ablations(board: Board) -> None:
    print('Table "tab:aba:2" (P = 20%, mean over the four types; paper / ours):\n')
    print("| model | return | CLEVER-Q (l2) | AC-Rate (%) | AC-Rate on interfered steps (%), ours |")
    print("|---|---:|---:|---:|---:|")
    for agent in ABLATION_ROWS:
        paper = PAPER_ABLATIONS.get(agent)
        ret = board.per_seed(agent, TYPES, returns_at("p=0.20"), returns=True)
        clever = board.per_seed(agent, TYPES, clever_q_at("p=0.20"))
        ac = board.per_seed(agent, TYPES, ac_rate_at("p=0.20"))
        ac_pct = None if ac is None else 100 * ac
        interfered = board.per_seed(agent, TYPES, ac_rate_at("p=0.20", "ac_rate_interfered"))
        cols = [(paper[i] if paper else None, ours, d) for i, (ours, d) in enumerate(((ret, 1), (clever, 3), (ac_pct, 1)))]
        print(f"| `{agent}` | " + " | ".join(f"{'-' if p is None else p} / {cell(o, d)}" for p, o, d in cols)
              + f" | {cell(None if interfered is None else 100 * interfered)} |")
    print('\nTable "tab:rbt1" (Gaussian noise, trained at 20%; return / CLEVER-Q (l2); paper, then ours):\n')
    print("| model | P = 10% | P = 20% | P = 30% | P = 40% |")
    print("|---|---:|---:|---:|---:|")
    for agent, paper in PAPER_RBT1.items():
        row = []
        for (p_ret, p_cq), level in zip(paper, ("p=0.10", "p=0.20", "p=0.30", "p=0.40")):
            ret = board.per_seed(agent, ("gaussian-v0",), returns_at(level), returns=True)
            clever = board.per_seed(agent, ("gaussian-v0",), clever_q_at(level))
            row.append(f"{p_ret} / {p_cq}; {cell(ret)} / {cell(clever, 3)}")
        print(f"| `{agent}` | " + " | ".join(row) + " |")


def main_table(board: Board) -> None:
    complete = {agent for agent, *_ in board.entries if all((agent, kind, kind) in board.entries for kind in TYPES)}
    agents = sorted(complete | set(PAPER_MAIN))
    print('Table "tab:sp:41" (mean return over the four types; paper, then ours with its interval):\n')
    print("| model | " + " | ".join(LEVELS) + " |")
    print("|---|" + "---:|" * len(LEVELS))
    for agent in agents:
        paper = PAPER_MAIN.get(agent)
        cols = []
        for i, level in enumerate(LEVELS):
            ours = cell(board.per_seed(agent, TYPES, returns_at(level), returns=True))
            cols.append(f"{paper[i]}; {ours}" if paper else ours)
        print(f"| `{agent}` | " + " | ".join(cols) + " |")


def table1(board: Board) -> None:
    print('Table 1 ("tab:table:1"; trained at 20% and tested at P under one type; AC-Rate (%) / CLEVER-Q (l2 for '
          'Gaussian, l-inf for FGSM); paper, then ours):\n')
    print("| type | model | P = 10% | P = 20% | P = 30% |")
    print("|---|---|---:|---:|---:|")
    for kind, norm in (("gaussian-v0", "2"), ("fgsm-v0", "inf")):
        for agent, paper in PAPER_TABLE1[kind].items():
            row = []
            for (p_ac, p_cq), level in zip(paper, ("p=0.10", "p=0.20", "p=0.30")):
                ac = board.per_seed(agent, (kind,), ac_rate_at(level))
                clever = board.per_seed(agent, (kind,), clever_q_at(level, norm))
                row.append(f"{p_ac} / {p_cq}; {cell(None if ac is None else 100 * ac)} / {cell(clever, 3)}")
            print(f"| `{kind}` | `{agent}` | " + " | ".join(row) + " |")


def transfer(board: Board) -> None:
    for agent, paper in PAPER_TRANSFER.items():
        print(f'\nTable "tab:transfer:{agent.split("-")[0].upper()}" ({agent}, trained at 20% under the row\'s type, '
              'tested at P = 20% under the column\'s; paper, then ours):\n')
        print("| train / test | " + " | ".join(TYPES) + " | clean (p = 0), ours |")
        print("|---|" + "---:|" * (len(TYPES) + 1))
        for kind, paper_row in zip(TYPES, paper):
            cols = [f"{p}; {cell(board.per_seed(agent, (kind,), returns_at('p=0.20'), returns=True, test=test))}"
                    for p, test in zip(paper_row, TYPES)]
            clean = cell(board.per_seed(agent, (kind,), returns_at("p=0.00"), returns=True))
            print(f"| `{kind}` | " + " | ".join(cols) + f" | {clean} |")
    transfer_gap(board)


def paired_difference(a: np.ndarray, b: np.ndarray) -> str:
    """Mean of ``a - b`` (one column) over seeds, with its bootstrap interval, and the seeds where a > b / a < b."""
    diff = a - b
    mean, low, high = mean_and_interval(diff)
    return f"{mean:+.1f} [{low:+.1f}, {high:+.1f}], {int((diff > 0).sum())} / {int((diff < 0).sum())}"


def transfer_gap(board: Board) -> None:
    print('\nCIQ - DQN per cell of the transfer tables (P = 20%; paired over seeds 0-9, which play the same test '
          'episodes; then the seeds where CIQ is higher / lower, of 10):\n')
    print("| train / test | " + " | ".join(TYPES) + " |")
    print("|---|" + "---:|" * len(TYPES))
    for kind in TYPES:
        cols = []
        for test in TYPES:
            ciq, dqn = (board.per_seed(agent, (kind,), returns_at("p=0.20"), returns=True, test=test)
                        for agent in ("ciq-v0", "dqn-v0"))
            cols.append("not run" if ciq is None or dqn is None else paired_difference(ciq, dqn))
        print(f"| `{kind}` | " + " | ".join(cols) + " |")


def markov(board: Board) -> None:
    env = 1 if board.path.stem.startswith("cartpole") else 2
    print(f'Table "tab:markov" (Env{env}, {board.path.stem}: trained under 20% i.i.d. Gaussian noise, tested under '
          'the Markov schedule; paper, then ours):\n')
    print("| model | Markov | i.i.d. 10% (the Markov schedule's stationary level), ours | CIQ - model under Markov, "
          "paired over seeds; seeds where CIQ is higher / lower |")
    print("|---|---:|---:|---:|")
    ciq = board.per_seed("ciq-v0", ("gaussian-v0",), returns_at("markov"), returns=True)
    for agent, paper in PAPER_MARKOV.items():
        markov_returns = board.per_seed(agent, ("gaussian-v0",), returns_at("markov"), returns=True)
        iid = cell(board.per_seed(agent, ("gaussian-v0",), returns_at("p=0.10"), returns=True))
        gap = ("-" if agent == "ciq-v0" else "not run" if ciq is None or markov_returns is None
               else paired_difference(ciq, markov_returns))
        print(f"| `{agent}` | {paper[env - 1]}; {cell(markov_returns)} | {iid} | {gap} |")


#: the adversarial grid's rows, in the order of the analysis
ADVERSARIAL_ROWS = ("dqn-v0", "dqn-matched-v0", "ciq-v0")
WORST_CASE = "worst-case-v0"


def adversarial(board: Board) -> None:
    """Trained under 20% FGSM, tested under the worst case over the attack suite (the adversarial grid)."""
    print("Trained under 20% FGSM; return under worst-case-v0 at each i.i.d. level, then under FGSM (the same "
          "networks and episodes), and what the worst case costs beyond FGSM at 20%, paired over seeds:\n")
    levels = LEVELS[1:-1]
    print("| model | " + " | ".join(f"{lv} worst case; FGSM" for lv in levels) + " | FGSM - worst case at 20% |")
    print("|---|" + "---:|" * (len(levels) + 1))
    rows = {}
    for agent in ADVERSARIAL_ROWS:
        pairs = {level: (board.per_seed(agent, ("fgsm-v0",), returns_at(level), returns=True, test=WORST_CASE),
                         board.per_seed(agent, ("fgsm-v0",), returns_at(level), returns=True)) for level in levels}
        worst, fgsm = pairs["p=0.20"]
        rows[agent] = worst
        gap = "not run" if worst is None or fgsm is None else paired_difference(fgsm, worst)
        print(f"| `{agent}` | " + " | ".join(f"{cell(w)}; {cell(f)}" for w, f in pairs.values()) + f" | {gap} |")
    print("\nCIQ - model under the worst case at 20%, paired over seeds (seeds where CIQ is higher / lower):\n")
    for agent in ADVERSARIAL_ROWS[:-1]:
        ciq, other = rows["ciq-v0"], rows[agent]
        gap = "not run" if ciq is None or other is None else paired_difference(ciq, other)
        print(f"- `{agent}`: {gap}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("table", choices=("ablations", "main", "table1", "transfer", "markov", "adversarial"))
    p.add_argument("--board", type=Path, default=BOARD)
    args = p.parse_args()
    board = Board(args.board)
    {"ablations": ablations, "main": main_table, "table1": table1, "transfer": transfer, "markov": markov,
     "adversarial": adversarial}[args.table](board)


if __name__ == "__main__":
    main()
