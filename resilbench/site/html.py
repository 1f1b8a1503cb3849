"""The HTML of the leaderboard site: one page per leaderboard file and an index, each a single file.

Each page carries its style sheet and its one script (table sorting) inline
and its plots as inline SVG, so a page opens from disk, offline, alone.
Every value that comes from a file is escaped.
"""

from __future__ import annotations

import os
import shlex
from html import escape
from pathlib import Path
from typing import Any

from resilbench.site import figures
from resilbench.site.assets import CSS, JS
from resilbench.site.data import Page, Row, Section, condition_order


def shell(title: str, body: str, home: str) -> str:
    top = f'<header class="top"><a href="{escape(home)}">resilbench leaderboards</a></header>'
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f'<link rel="icon" href="data:,"><title>{escape(title)}</title>'
            f"<style>{CSS}</style></head><body>{top}<main>{body}</main>"
            f"<script>{JS}</script></body></html>\n")


def _num(value: float | None, digits: int = 1, scale: float = 1.0, suffix: str = "") -> str:
    if value is None:
        return '<td data-v="">-</td>'
    return f'<td data-v="{value * scale:.6g}">{value * scale:.{digits}f}{suffix}</td>'


def _with_interval(value: float | None, interval: list[float | None] | None, digits: int = 1) -> str:
    if value is None:
        return '<td data-v="">-</td>'
    low, high = interval or (None, None)
    ci = "" if low is None or high is None else f"<small>[{low:.{digits}f}, {high:.{digits}f}]</small>"
    return f'<td data-v="{value:.6g}">{value:.{digits}f}{ci}</td>'


def _header(name: str, numeric: bool = True, title: str = "") -> str:
    hint = f' title="{escape(title)}"' if title else ""
    kind = "num" if numeric else "text"
    css = "sortable" if numeric else "sortable text"
    return f'<th class="{css}" data-type="{kind}" scope="col"{hint}>{escape(name)}</th>'


def section_table(section: Section) -> str:
    conditions = section.conditions
    head = section.headline
    headers = [_header("agent", False), _header("params", title="trainable parameters of one learner"),
               _header("seeds", title="seeds in the entry"),
               _header("solved", title="seeds that reached the env's target in training")]
    headers += [_header(c, title=f"mean return over seeds under {c}, with its interval") for c in conditions]
    headers += [_header(f"IQM {head}", title="interquartile mean over seeds, bootstrap interval"),
                _header("CLEVER-Q l2", title="CLEVER-Q on recorded clean states (l2), interval over seeds"),
                _header("radius l2", title="measured minimal adversarial radius (l2), mean over states"),
                _header("> radius", title="share of states whose CLEVER-Q score exceeds the measured radius"),
                _header(f"AC-Rate {head}", title="share of steps whose action is the clean observation's"),
                _header(f"recall {head}", title="label predictor: interfered steps detected"),
                _header(f"FPR {head}", title="label predictor: clean steps flagged as interfered"),
                _header(f"label acc. {head}"),
                '<th class="text" scope="col">provenance</th>']
    body = []
    for row in section.rows:
        e = row.entry
        outcomes = (row.result or {}).get("summary", {}).get("outcomes")
        solved = None if outcomes is None else outcomes.get("solved")
        cells = [f'<td class="text"><a href="#{row.anchor}">{escape(row.label)}</a></td>',
                 _num(e.get("parameters"), 0), _num(len(e["seeds"]), 0), _num(solved, 0)]
        cells += [_with_interval(row.score(c).get("mean_return"), row.score(c).get("ci")) for c in conditions]
        summary = row.condition_summary(head)
        cells.append(_with_interval(summary.get("iqm"), summary.get("iqm_ci")))
        clever = e["clever_q"].get("2") or {}
        if clever.get("applicable") is False:
            cells.append('<td data-v="" title="a hard switch without a soft relaxation">n/a</td>')
        else:
            cells.append(_with_interval(clever.get("mean"), clever.get("ci"), 3))
        cells += [_num(clever.get("adversarial_radius"), 3), _num(clever.get("exceeds_radius"), 0, 100, "%"),
                  _num(e["ac_rate"].get(head), 1, 100, "%"), _num(summary.get("label_recall"), 2),
                  _num(summary.get("label_false_positive_rate"), 2), _num(e["label_accuracy"].get(head), 2),
                  f'<td class="text"><a href="#{row.anchor}">entry</a></td>']
        body.append(f"<tr>{''.join(cells)}</tr>")
    return (f'<div class="scroll"><table class="sortable" id="table-{section.slug}"><thead><tr>{"".join(headers)}'
            f"</tr></thead><tbody>{''.join(body)}</tbody></table></div>")


def _figure(plot: str, caption: str, wide: bool = False) -> str:
    if not plot:
        return ""
    return f'<figure{" class=wide" if wide else ""}>{plot}<figcaption>{escape(caption)}</figcaption></figure>'


def section_html(section: Section, reference: str | None) -> str:
    base, improvements = figures.improvement_rows(section, reference)
    plots = [
        _figure(figures.robustness_curve(section),
                "Mean return over seeds at each i.i.d. test level; the band is its interval "
                "(the protocol's: percentile bootstrap for v2, Student t for v1)."),
        *[_figure(p, "One line per agent; entries at the default (calibrated) budget have no place on this axis.")
          for p in figures.option_curve_plots(section)],
        *[_figure(p, "From the entries' budget sweeps (resilbench run --eps-sweep): the test interference at every "
                     "eps of the grid on the same episodes; the band is the bootstrap interval over seeds.")
          for p in figures.budget_plots(section)],
        _figure(figures.interval_estimates(section),
                f"Point estimate (tick) and interval (bar) over seeds at {section.headline}; the IQM needs the "
                "entry's result file."),
        _figure(figures.improvement_plot(section, base, improvements),
                "P(X > Y): the chance that a seed of X beats a seed of Y (ties count one half), over the seeds both "
                "share, with a stratified bootstrap interval; the dashed line is 0.5."),
        _figure(figures.clever_q_plot(section),
                "CLEVER-Q estimates a lower bound of the minimal adversarial perturbation; the diamond is the "
                "radius a PGD search measured (an upper bound). A score above the radius is an estimate that "
                "cannot be right."),
        _figure(figures.ac_rate_curve(section), "AC-Rate at each i.i.d. test level, mean over the scored seeds."),
    ]
    notes = [f"{escape(r.label)}: {escape(r.result_note)}" for r in section.rows if r.result_note]
    shared = f" Options of every entry: {escape(', '.join(section.shared_options))}." if section.shared_options else ""
    note_html = "".join(f'<p class="note">{n}</p>' for n in notes)
    return (f'<section class="board-section" id="{section.slug}"><h2>{escape(_titled(section))}</h2>'
            f'<p class="meta">{len(section.rows)} entries; ranked by mean return at {escape(section.headline)}; '
            f"click a column header to sort.{shared}</p>"
            f"{section_table(section)}{note_html}<div class=\"plots\">{''.join(plots)}</div></section>")


def run_command(request: dict[str, Any], seeds: list[int]) -> str | None:
    """The ``resilbench run`` command of a recorded request, or ``None`` when its seeds are not a range."""
    if not seeds or sorted(seeds) != list(range(min(seeds), min(seeds) + len(seeds))):
        return None
    words = ["resilbench", "run", "--env", request["env_id"], "--agent", request["agent_id"],
             "--interference", request["interference_id"]]
    if request.get("level") is not None:
        words += ["--level", f"{request['level']:g}"]
    if request.get("test_interference_id"):
        words += ["--test-interference", request["test_interference_id"]]
    words += ["--seed", str(min(seeds)), "--seeds", str(len(seeds)), "--protocol", request["protocol_id"]]
    for flag, key in (("-o", "agent_options"), ("-i", "interference_options"), ("-e", "env_options")):
        for name, value in sorted((request.get(key) or {}).items()):
            words += [flag, f"{name}={value}"]
    if request.get("shared_parameters"):
        words.append("--shared-parameters")
    if request.get("eps_grid"):
        words += ["--eps-grid", ",".join(f"{e:g}" for e in request["eps_grid"])]
    if request.get("eps_levels"):
        words += ["--eps-levels", ",".join(f"{p:g}" for p in request["eps_levels"])]
    if request.get("eps_sweep") and not (request.get("eps_grid") or request.get("eps_levels")):
        words.append("--eps-sweep")
    return " ".join(shlex.quote(str(w)) for w in words)


def provenance_html(row: Row, section: Section, page_dir: Path, link_results: bool) -> str:
    e, p = row.entry, row.entry["provenance"]
    recorded = escape(p["result_file"])
    if link_results and row.result_path is not None:
        href = Path(os.path.relpath(row.result_path.resolve(), page_dir.resolve())).as_posix()
        result_file = f'<a href="{escape(href)}">{recorded}</a>'
    else:
        result_file = f"<code>{recorded}</code>"
    machine = p.get("machine") or {}
    items = [("result file", f"{result_file} (relative to the leaderboard file)"),
             ("result SHA-256", f"<code>{escape(p['result_sha256'])}</code>"),
             ("result digest", f"<code>{escape(e['result_digest'])}</code>"),
             ("config hash", f"<code>{escape(e['config_hash'])}</code>"),
             ("seeds", escape(", ".join(map(str, e["seeds"])))),
             ("resilbench", escape(f"{p['resilbench_version']}, commit {p.get('git_commit') or 'unknown'}")),
             ("created", escape(p["created"])),
             ("machine", escape(", ".join(f"{k} {machine[k]}" for k in ("platform", "cpu_count", "torch")
                                          if k in machine)))]
    if row.result is not None and (command := run_command(row.result.get("request") or {}, e["seeds"])):
        items.append(("regenerate", f"<code>{escape(command)}</code>"))
    if row.result_note:
        items.append(("note", escape(row.result_note)))
    body = "".join(f"<dt>{k}</dt><dd>{v}</dd>" for k, v in items)
    return (f'<section class="entry" id="{row.anchor}"><h3>{escape(row.label)}: {escape(section.title)}</h3>'
            f'<dl class="provenance">{body}</dl></section>')


def overview_table(page: Page) -> str:
    """Agents (rows) by section (columns): the mean return at each section's training level, with its interval.

    A section with several entries of one agent (an eps varied across runs)
    gives their count instead, and links to the section.
    """
    if len(page.sections) < 2:
        return ""
    agents = sorted({r.entry["agent"] for s in page.sections for r in s.rows})
    headers = [_header("agent", False)] + [_header(_titled(s), title=f"mean return at {s.headline}")
                                           for s in page.sections]
    body = []
    for agent in agents:
        cells = [f'<td class="text">{escape(agent)}</td>']
        for section in page.sections:
            rows = [r for r in section.rows if r.entry["agent"] == agent]
            if len(rows) == 1:
                score = rows[0].score(section.headline)
                cells.append(_with_interval(score.get("mean_return"), score.get("ci")))
            elif rows:
                cells.append(f'<td data-v=""><a href="#{section.slug}">{len(rows)} entries</a></td>')
            else:
                cells.append('<td data-v="">-</td>')
        body.append(f"<tr>{''.join(cells)}</tr>")
    return ('<h2 id="overview">Overview</h2><p class="meta">Mean return over seeds at each section\'s training '
            "level, with its interval. The adversarial score is the worst case over the attack suite "
            "(worst-case-v0, first); a single gradient attack only bounds the harm from below.</p>"
            f'<div class="scroll"><table class="sortable" id="table-overview"><thead><tr>{"".join(headers)}</tr>'
            f"</thead><tbody>{''.join(body)}</tbody></table></div>")


def _titled(section: Section) -> str:
    if section.attack == "worst case":
        return f"adversarial (worst case): {section.title}"
    if section.attack == "single attack":
        return f"{section.title} (single attack)"
    return section.title


def page_html(page: Page, page_dir: Path, reference: str | None, link_results: bool) -> str:
    board = page.board
    toc = "".join(f'<li><a href="#{s.slug}">{escape(s.title)}</a> ({len(s.rows)})</li>' for s in page.sections)
    title = f"{board['env_id']}, protocol {board['protocol_id']}"
    body = [f"<h1>{escape(title)}</h1>",
            f'<p class="meta">{len(board["entries"])} entries, built {escape(board["built"])} by resilbench '
            f'{escape(board["resilbench_version"])}; every entry links to its provenance.</p>',
            f'<nav class="toc"><ul>{toc}</ul></nav>', overview_table(page)]
    body += [section_html(s, reference) for s in page.sections]
    body.append('<h2 id="provenance">Provenance</h2>')
    body += [provenance_html(r, s, page_dir, link_results) for s in page.sections for r in s.rows]
    depth = page.slug.count("/")
    return shell(f"{title} - resilbench", "".join(body), "../" * depth + "index.html")


def index_html(pages: list[Page], empty_note: str | None = None) -> str:
    rows = []
    for page in pages:
        board = page.board
        sections = ", ".join(f'<a href="{escape(page.slug)}#{s.slug}">{escape(s.title)}</a>' for s in page.sections)
        conditions = sorted({c for s in page.sections for c in s.conditions}, key=condition_order)
        rows.append(f'<tr><td class="text"><a href="{escape(page.slug)}">{escape(board["env_id"])}</a></td>'
                    f'<td class="text">{escape(board["protocol_id"])}</td>{_num(len(board["entries"]), 0)}'
                    f'<td class="text">{escape(", ".join(conditions))}</td><td class="text">{sections}</td></tr>')
    headers = (_header("env", False) + _header("protocol", False) + _header("entries") +
               '<th class="text" scope="col">test conditions</th><th class="text" scope="col">sections</th>')
    table = (f'<div class="scroll"><table class="sortable" id="table-index"><thead><tr>{headers}</tr></thead>'
             f"<tbody>{''.join(rows)}</tbody></table></div>") if rows else ""
    note = f'<p class="note">{escape(empty_note)}</p>' if empty_note else ""
    body = ("<h1>resilbench leaderboards</h1>"
            '<p class="meta">One page per leaderboard file (one protocol, one env): per training interference, a '
            "sortable table with intervals and parameter counts, robustness curves, interval estimates, "
            "probabilities of improvement, CLEVER-Q with the measured radius, AC-Rate and detection, and each "
            "entry's provenance.</p>" + note + table)
    return shell("resilbench leaderboards", body, "index.html")
