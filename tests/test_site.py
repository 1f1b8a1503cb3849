"""The leaderboard site (resilbench leaderboard render): built from real smoke runs, checked as files and in
headless Chromium (Debian's chromium package; CI installs it, see .ci/run)."""

from __future__ import annotations

import base64
import contextlib
import copy
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path

import pytest

from resilbench import leaderboard as lb
from resilbench.compare import compare
from resilbench.harness.run import RunRequest, run_benchmarks
from resilbench.results import read_json, write_json_atomic
from resilbench.site import render
from resilbench.site.data import load_pages
from resilbench.site.figures import improvement_rows
from resilbench.site.html import run_command


def _make_runs(runs: str) -> None:
    """Six smoke-v2 runs (2 seeds each): dqn and ciq under black-out, and under FGSM at eps 0.05 and 0.2 (dqn;
    that run with a budget sweep over eps 0.1 and 0.5), and ciq trained under FGSM at eps 0.05 and tested under
    the worst case of the attack suite."""
    import torch

    def request(agent, kind, eps_grid=None, test=None, **options):
        return RunRequest(agent_id=agent, interference_id=kind, protocol_id="smoke-v2", out_dir=runs, n_seeds=2,
                          interference_options=options, eps_grid=eps_grid, test_interference_id=test)

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run_benchmarks([request("dqn", "blackout"), request("dqn", "fgsm", eps=0.05)], progress=False)
        run_benchmarks([request("dqn", "fgsm", eps_grid=(0.1, 0.5), eps=0.2)], progress=False)
        run_benchmarks([request("ciq", "blackout"), request("ciq", "fgsm", eps=0.05)], progress=False)
        run_benchmarks([request("ciq", "fgsm", test="worst-case-v0", eps=0.05)], progress=False)
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The runs of :func:`_make_runs` (made once per test session, whatever the number of xdist workers), their
    leaderboard and its site, in a folder of this worker's own."""
    import fcntl

    base = tmp_path_factory.getbasetemp()
    shared = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "site-runs"
    with open(f"{shared}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (shared / "done").exists():
            _make_runs(str(shared / "runs"))
            (shared / "done").write_text("")
    root = tmp_path_factory.mktemp("site")
    shutil.copytree(shared / "runs", root / "runs")
    (board_path,) = lb.build([str(root / "runs")], root / "leaderboards", report=lambda line: None)
    rendered = render([str(root / "leaderboards")], root / "out")
    return root, board_path, rendered


class _Page(HTMLParser):
    """The tables (rows of cells, with each cell's data-v), the links, and the ids of an HTML page."""

    def __init__(self):
        super().__init__()
        self.tables, self.links, self.ids, self.srcs = {}, [], set(), []
        self._table = self._row = self._cell = None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if "id" in attrs:
            self.ids.add(attrs["id"])
        if "src" in attrs:
            self.srcs.append(attrs["src"])
        if tag == "a" and "href" in attrs:
            self.links.append(attrs["href"])
        if tag == "link" and attrs.get("rel") == "stylesheet":
            self.srcs.append(attrs.get("href"))
        if tag == "table":
            self._table = self.tables.setdefault(attrs.get("id"), {"head": [], "rows": []})
        elif tag == "tr" and self._table is not None:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = {"text": "", "v": attrs.get("data-v")}

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append(self._cell)
            self._cell = None
        elif tag == "tr" and self._row is not None:
            part = "head" if self._row and self._table["head"] == [] and not self._table["rows"] else "rows"
            self._table[part].append(self._row)
            self._row = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell["text"] += data


def _parse(path: Path) -> _Page:
    parser = _Page()
    parser.feed(path.read_text())
    return parser


def _board_page(site) -> Path:
    root, _, rendered = site
    return rendered.out_dir / "smoke-v2" / "cartpole-v0.html"


def test_render_writes_an_index_and_one_self_contained_page_per_leaderboard(site):
    root, board_path, rendered = site
    assert sorted(p.relative_to(rendered.out_dir).as_posix() for p in rendered.files) == [
        "index.html", "smoke-v2/cartpole-v0.html"]
    assert rendered.boards == 1 and rendered.entries == 6
    index = _parse(rendered.out_dir / "index.html")
    assert "smoke-v2/cartpole-v0.html" in index.links
    page = _parse(_board_page(site))
    assert page.srcs == [], "a page loads nothing: style, script and plots are inline"
    text = _board_page(site).read_text()
    assert not re.search(r"""(href|src)=["']?(https?:)?//""", text)
    assert text.count("<svg") >= 10 and "<script>" in text and "<style>" in text
    assert not list(rendered.out_dir.rglob("*.tmp"))


def test_one_sortable_table_per_training_interference_with_intervals_and_parameter_counts(site):
    _, board_path, _ = site
    board = read_json(board_path, schema="leaderboard")
    page = _parse(_board_page(site))
    tables = {k: v for k, v in page.tables.items() if k.startswith("table-") and k != "table-overview"}
    assert sorted(tables) == ["table-blackout-v0-0.2-blackout-v0", "table-fgsm-v0-0.2-fgsm-v0",
                            "table-fgsm-v0-0.2-worst-case-v0"]
    assert sum(len(t["rows"]) for t in tables.values()) == len(board["entries"])
    blackout = tables["table-blackout-v0-0.2-blackout-v0"]
    header = [c["text"].strip() for c in blackout["head"][0]]
    assert header[:4] == ["agent", "params", "seeds", "solved"]
    assert {"p=0.00", "p=0.20", "cosine", "markov", "CLEVER-Q l2", "radius l2", "recall p=0.20"} <= set(header)
    by_agent = {e["agent"]: e for e in board["entries"] if e["interference"] == "blackout-v0"}
    for row in blackout["rows"]:
        entry = by_agent[row[0]["text"]]
        assert entry["parameters"] > 0
        assert row[1]["v"] == str(entry["parameters"])
        cell = row[header.index("p=0.20")]
        low, high = entry["scores"]["p=0.20"]["ci"]
        assert float(cell["v"]) == pytest.approx(entry["scores"]["p=0.20"]["mean_return"])
        assert f"[{low:.1f}, {high:.1f}]" in cell["text"]
    # ranked by the headline condition (the training level), best first
    means = [float(r[header.index("p=0.20")]["v"]) for r in blackout["rows"]]
    assert means == sorted(means, reverse=True)


def test_the_overview_gives_each_agent_its_return_per_section(site):
    _, board_path, _ = site
    board = read_json(board_path)
    overview = _parse(_board_page(site)).tables["table-overview"]
    assert [c["text"] for c in overview["head"][0]] == [
        "agent", "adversarial (worst case): fgsm-v0 at p = 0.2, tested under worst-case-v0", "blackout-v0 at p = 0.2",
        "fgsm-v0 at p = 0.2 (single attack)"], "the worst case first; one gradient attack is never the adversarial score"
    rows = {r[0]["text"]: r for r in overview["rows"]}
    assert sorted(rows) == ["ciq-v0", "dqn-v0"]
    for agent, row in rows.items():
        entry = next(e for e in board["entries"] if e["agent"] == agent and e["interference"] == "blackout-v0")
        assert float(row[2]["v"]) == pytest.approx(entry["scores"]["p=0.20"]["mean_return"])
    worst = next(e for e in board["entries"] if e["test_interference"] == "worst-case-v0")
    assert float(rows["ciq-v0"][1]["v"]) == pytest.approx(worst["scores"]["p=0.20"]["mean_return"])
    assert rows["dqn-v0"][1]["v"] == "", "dqn has no worst-case entry"
    assert rows["dqn-v0"][3]["text"] == "2 entries", "two eps: no one number"
    assert rows["ciq-v0"][3]["v"] not in ("", None)


def test_the_eps_budget_curve_places_each_entry_at_its_eps(site):
    text = _board_page(site).read_text()
    match = re.search(r'<svg class="plot" data-kind="line"[^>]*aria-label="Return at p=0.20 vs eps".*?</svg>', text)
    assert match, "the FGSM section has a return-vs-eps curve"
    points = re.findall(r"<title>([^<]*): eps ([0-9.]+), ", match.group(0))
    assert sorted(points) == [("dqn-v0", "0.05"), ("dqn-v0", "0.2")], "ciq has one eps: no curve of its own"


def test_the_budget_sweep_curves_come_from_the_result_files_summary(site):
    root, board_path, _ = site
    text = _board_page(site).read_text()
    for setting in ("p=1.00", "p=0.20"):
        match = re.search(rf'aria-label="Return vs attack budget at {setting} \(budget sweep\)".*?</svg>', text)
        assert match, setting
        points = re.findall(r"<title>([^<]*): eps \(calibrated std\) ([0-9.]+), ([0-9.]+)", match.group(0))
        board = read_json(board_path)
        entry = next(e for e in board["entries"] if e["config"].get("budget"))
        curve = read_json(board_path.parent / entry["provenance"]["result_file"])["summary"]["budget"][setting]
        assert points == [("dqn-v0 (eps=0.2)", f"{p['eps']:g}", f"{p['mean_return']:.2f}") for p in curve]
    assert "AC-Rate vs attack budget at p=1.00" in text
    assert "--protocol smoke-v2 -i eps=0.2 --eps-grid 0.1,0.5</code>" in text


def test_probability_of_improvement_is_what_compare_computes(site):
    root, board_path, _ = site
    (page,) = load_pages([board_path])
    section = next(s for s in page.sections if s.interference == "blackout-v0")
    base, rows = improvement_rows(section, "ciq")
    assert base.entry["agent"] == "ciq-v0" and len(rows) == 1
    (found,) = rows
    expected = compare(base.result, found["row"].result, reps=500)["conditions"]["p=0.20"]
    assert found["value"] == expected["probability_of_improvement"]
    assert [found["low"], found["high"]] == expected["probability_of_improvement_ci"]


def test_every_entry_links_to_its_provenance_and_its_result_file(site):
    _, board_path, _ = site
    board = read_json(board_path, schema="leaderboard")
    path = _board_page(site)
    page = _parse(path)
    for entry in board["entries"]:
        anchor = "e-" + entry["result_digest"][:16]
        assert anchor in page.ids and f"#{anchor}" in page.links
    results = [href for href in page.links if href.endswith("results.json")]
    assert len(results) == len(board["entries"])
    shas = {hashlib.sha256((path.parent / href).read_bytes()).hexdigest() for href in results}
    assert shas == {e["provenance"]["result_sha256"] for e in board["entries"]}
    text = path.read_text()
    assert "resilbench run --env cartpole-v0 --agent dqn --interference fgsm --seed 0 --seeds 2 --protocol smoke-v2 " \
           "-i eps=0.2" in text


def test_run_command_gives_back_the_recorded_request():
    request = {"env_id": "cartpole-v0", "agent_id": "ciq", "interference_id": "gaussian", "level": 0.3,
               "test_interference_id": "blackout", "protocol_id": "ciq-aaai22-v2", "agent_options": {"lr": "1e-3"},
               "interference_options": {"sigma": "0.5"}, "env_options": {}, "shared_parameters": False}
    assert run_command(request, [3, 4, 5]) == (
        "resilbench run --env cartpole-v0 --agent ciq --interference gaussian --level 0.3 --test-interference "
        "blackout --seed 3 --seeds 3 --protocol ciq-aaai22-v2 -o lr=1e-3 -i sigma=0.5")
    assert run_command(request, [0, 2]) is None, "seeds that are not a range have no one command"
    sweep = request | {"eps_sweep": True, "eps_grid": None, "eps_levels": [1.0, 0.2]}
    assert run_command(sweep, [0]).endswith("-i sigma=0.5 --eps-levels 1,0.2")
    assert run_command(sweep | {"eps_levels": None}, [0]).endswith("-i sigma=0.5 --eps-sweep")


def _copy_board(site, tmp_path, change) -> Path:
    _, board_path, _ = site
    board = copy.deepcopy(read_json(board_path))
    change(board)
    target = tmp_path / "smoke-v2" / "cartpole-v0.json"
    write_json_atomic(target, board)
    return target


def test_a_board_without_its_result_files_or_parameter_counts_still_renders(site, tmp_path):
    def drop(board):
        for entry in board["entries"]:
            entry.pop("parameters", None)

    target = _copy_board(site, tmp_path, drop)  # moved: its result files are not beside it
    rendered = render([str(target)], tmp_path / "out")
    text = (rendered.out_dir / "smoke-v2" / "cartpole-v0.html").read_text()
    assert text.count("its result file is not here") == 2 * 6, "under its table and in its provenance"
    assert "Probability of improvement" not in text, "no per-seed scores, no probability of improvement"
    page = _parse(rendered.out_dir / "smoke-v2" / "cartpole-v0.html")
    rows = [r for k, t in page.tables.items() if k != "table-overview" for r in t["rows"]]
    assert {r[1]["text"] for r in rows} == {"-"}, "an absent parameter count is shown as absent"
    assert "Return vs test interference level" in text, "the entries' own numbers are still plotted"


def test_a_result_file_changed_since_the_build_is_not_used(site, tmp_path):
    root, board_path, _ = site
    shutil.copytree(root, tmp_path / "copy", ignore=shutil.ignore_patterns("out*"))
    board = read_json(tmp_path / "copy" / board_path.relative_to(root))
    victim = tmp_path / "copy" / board_path.relative_to(root).parent / board["entries"][0]["provenance"]["result_file"]
    victim.write_text(victim.read_text() + "\n")
    rendered = render([str(tmp_path / "copy" / "leaderboards")], tmp_path / "out")
    assert (rendered.out_dir / "smoke-v2" / "cartpole-v0.html").read_text().count("changed since the leaderboard") == 2


@pytest.mark.parametrize("damage", [
    lambda d: d.update(runs="x"),
    lambda d: d["summary"]["conditions"]["p=0.20"].update(iqm="high"),
    lambda d: d["runs"][0]["eval"]["p=0.00"].update(mean_return=[1]),
    lambda d: d["runs"][0]["train"].pop("episodes_to_target"),
    lambda d: d["config"]["env"].pop("spec"),
])
def test_a_result_file_the_site_would_misread_is_left_out_with_a_note(site, tmp_path, damage):
    """A result file edited and its SHA-256 forged in the leaderboard: the site says so, and never raises."""
    root, board_path, _ = site
    shutil.copytree(root, tmp_path / "copy", ignore=shutil.ignore_patterns("out*"))
    copied = tmp_path / "copy" / board_path.relative_to(root)
    board = read_json(copied)
    entry = board["entries"][0]
    victim = copied.parent / entry["provenance"]["result_file"]
    document = json.loads(victim.read_text())
    damage(document)
    victim.write_text(json.dumps(document))
    entry["provenance"]["result_sha256"] = hashlib.sha256(victim.read_bytes()).hexdigest()
    write_json_atomic(copied, board)
    rendered = render([str(copied)], tmp_path / "out")
    assert "is not a result the site can read" in (rendered.out_dir / "smoke-v2" / "cartpole-v0.html").read_text()


def test_labels_name_only_the_options_an_entry_does_not_share_with_its_section(site, tmp_path):
    def add_option(board):
        for entry in board["entries"]:
            if entry["interference"] == "fgsm-v0":
                for phase in ("train", "test"):
                    entry["config"]["interference"][phase]["options"]["norm"] = "linf"

    rendered = render([str(_copy_board(site, tmp_path, add_option))], tmp_path / "out")
    page = _parse(rendered.out_dir / "smoke-v2" / "cartpole-v0.html")
    labels = sorted(r[0]["text"] for r in page.tables["table-fgsm-v0-0.2-fgsm-v0"]["rows"])
    assert labels == ["ciq-v0 (eps=0.05)", "dqn-v0 (eps=0.05)", "dqn-v0 (eps=0.2)"]
    assert "Options of every entry: norm=linf." in (rendered.out_dir / "smoke-v2" / "cartpole-v0.html").read_text()


def test_text_from_files_is_escaped(site, tmp_path):
    def rename(board):
        board["entries"][0]["agent"] = '<img src=x onerror="alert(1)">'

    rendered = render([str(_copy_board(site, tmp_path, rename))], tmp_path / "out")
    text = (rendered.out_dir / "smoke-v2" / "cartpole-v0.html").read_text()
    assert "<img" not in text and "&lt;img src=x onerror=&quot;alert(1)&quot;&gt;" in text


def test_rendering_is_deterministic_and_atomic(site, tmp_path, monkeypatch):
    root, board_path, rendered = site
    again = render([str(board_path.parent.parent)], root / "out-again")  # beside out/: the same relative links
    for a, b in zip(sorted(rendered.files), sorted(again.files), strict=True):
        assert a.read_bytes() == b.read_bytes()
    before = (root / "out-again" / "index.html").read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        render([str(board_path.parent.parent)], root / "out-again")
    assert (root / "out-again" / "index.html").read_bytes() == before
    assert not [p for p in (root / "out-again").rglob("*") if p.name.endswith(".tmp")]


@pytest.mark.parametrize("case, message", [
    ("missing", "does not exist"),
    ("corrupt", "cannot read JSON"),
    ("result", "does not match the leaderboard schema"),
    ("empty", "no leaderboard files under"),
    ("out-is-a-file", "is a file"),
    ("reference", "no entry of that agent"),
    ("odd-entry", "a leaderboard entry has an unexpected shape"),
])
def test_bad_input_is_a_one_line_error(site, tmp_path, case, message):
    root, board_path, _ = site
    out, source = tmp_path / "out", tmp_path / "in"
    source.mkdir()
    if case == "missing":
        source = tmp_path / "nothing-here"
    elif case == "corrupt":
        source = source / "board.json"
        source.write_text('{"schema_version": ')
    elif case == "result":
        source = next((root / "runs").rglob("results.json"))
    elif case == "out-is-a-file":
        out.write_text("")
        source = board_path
    elif case == "odd-entry":  # schema-valid (config is any object), but not what build writes
        board = read_json(board_path)
        board["entries"][0]["config"]["interference"] = "blackout"
        source = source / "smoke-v2" / "cartpole-v0.json"
        write_json_atomic(source, board)
    extra = ["--reference", "dvrlq"] if case == "reference" else []
    if case == "reference":
        source = board_path
    proc = subprocess.run([sys.executable, "-m", "resilbench.cli", "leaderboard", "render", str(out), str(source),
                           *extra], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert message in proc.stderr


def test_the_cli_renders_and_says_where(site, tmp_path):
    _, board_path, _ = site
    proc = subprocess.run([sys.executable, "-m", "resilbench.cli", "leaderboard", "render", str(tmp_path / "o"),
                           str(board_path), "--validate", "--reference", "ciq"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "wrote 2 pages (1 leaderboards, 6 entries" in proc.stdout
    assert "Probability of improvement of ciq-v0" in (tmp_path / "o" / "smoke-v2" / "cartpole-v0.html").read_text()


# ----------------------------------------------------------------------------- headless Chromium

def _chromium() -> str | None:
    return next((found for name in ("chromium", "chromium-browser") if (found := shutil.which(name))), None)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    binary = _chromium()
    if binary is None:
        if os.environ.get("CI"):
            pytest.fail("CI must test the site in headless Chromium: .ci/run installs Debian's chromium package")
        pytest.skip("headless Chromium is not installed here (apt-get install chromium); CI installs it")
    client = _DevTools(binary, tmp_path_factory.mktemp("chromium"))
    yield client
    client.close()


class _DevTools:
    """Headless Chromium driven over its DevTools protocol: one page, its console and exceptions recorded."""

    def __init__(self, binary: str, profile: Path):
        from websockets.sync.client import connect

        self._stack = contextlib.ExitStack()
        self.process = subprocess.Popen(
            [binary, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
             "--disable-extensions", "--hide-scrollbars", "--window-size=1400,1000", f"--user-data-dir={profile}",
             "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 90
        while not (port_file.exists() and len(port_file.read_text().split()) >= 2):
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.close()
                raise RuntimeError("headless Chromium did not start")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=30) as answer:
            target = next(t for t in json.load(answer) if t["type"] == "page")
        self.socket = self._stack.enter_context(connect(target["webSocketDebuggerUrl"], max_size=None,
                                                        open_timeout=30))
        self.events: list[dict] = []
        self._id = 0
        for domain in ("Page", "Runtime", "Log"):
            self.call(f"{domain}.enable")

    def _receive(self) -> dict:
        message = json.loads(self.socket.recv(timeout=60))
        if "method" in message:
            self.events.append(message)
        return message

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self.socket.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            message = self._receive()
            if message.get("id") == self._id:
                assert "error" not in message, message["error"]
                return message["result"]

    def open(self, url: str) -> None:
        start = len(self.events)
        self.call("Page.navigate", url=url)
        while not any(e["method"] == "Page.loadEventFired" for e in self.events[start:]):
            self._receive()

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        assert "exceptionDetails" not in result, result["exceptionDetails"]
        return result["result"].get("value")

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and logged errors (a failed load, a refused request) so far."""
        found = []
        for event in self.events:
            params = event.get("params", {})
            if event["method"] == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
                found.append(" ".join(str(a.get("value", a.get("description"))) for a in params.get("args", [])))
            elif event["method"] == "Runtime.exceptionThrown":
                found.append(params["exceptionDetails"].get("text", "exception"))
            elif event["method"] == "Log.entryAdded" and params["entry"]["level"] == "error":
                found.append(params["entry"]["text"])
        return found

    def close(self) -> None:
        self._stack.close()
        self.process.terminate()
        try:
            self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()


_COLUMN = """(() => {{
  const table = document.getElementById({table!r});
  const index = Array.from(table.tHead.rows[0].cells).findIndex(th => th.textContent === {column!r});
  {action}
  return Array.from(table.tBodies[0].rows).map(r => [r.cells[0].textContent, r.cells[index].getAttribute("data-v"),
    table.tHead.rows[0].cells[index].getAttribute("aria-sort")]);
}})()"""


def _sorted_by(browser, table: str, column: str, clicks: int = 1):
    click = f"for (let i = 0; i < {clicks}; i++) table.tHead.rows[0].cells[index].click();"
    return browser.evaluate(_COLUMN.format(table=table, column=column, action=click))


def test_the_site_in_headless_chromium(site, browser, tmp_path):
    _, _, rendered = site
    browser.open((rendered.out_dir / "index.html").as_uri())
    assert browser.evaluate("document.querySelectorAll('#table-index tbody tr').length") == 1
    browser.open(_board_page(site).as_uri())
    assert browser.evaluate("document.title") == "cartpole-v0, protocol smoke-v2 - resilbench"

    # the tables sort: by name, by a number (rows without one last), and back
    table = "table-fgsm-v0-0.2-fgsm-v0"
    names = [r[0] for r in _sorted_by(browser, table, "agent")]
    assert names == sorted(names, key=str.lower) and len(names) == 3
    descending = _sorted_by(browser, table, "agent")
    assert [r[0] for r in descending] == names[::-1] and descending[0][2] == "descending"
    for column in ("p=0.00", "CLEVER-Q l2", "params"):
        up = _sorted_by(browser, table, column)
        values = [float(v) for _, v, _ in up if v]
        assert values == sorted(values) and up[0][2] == "ascending", column
        down = [float(v) for _, v, _ in _sorted_by(browser, table, column) if v]
        assert down == sorted(values, reverse=True), column
    keyboard = browser.evaluate(_COLUMN.format(table=table, column="seeds", action=(
        "table.tHead.rows[0].cells[index].dispatchEvent(new KeyboardEvent('keydown', {key: 'Enter'}));")))
    assert keyboard[0][2] == "ascending", "a header sorts from the keyboard too"

    # the plots render: every one is laid out at a visible size (a one-entry interval plot is about 90 px high),
    # with visible marks in it
    plots = browser.evaluate("""Array.from(document.querySelectorAll('svg.plot')).map(svg => {
        const box = svg.getBoundingClientRect();
        const marks = Array.from(svg.querySelectorAll('circle.point, polyline.series, rect.interval, line.estimate'))
          .filter(m => { const b = m.getBBox(); return b.width > 0 || b.height > 0; }).length;
        return [svg.dataset.kind, svg.getAttribute('aria-label'), box.width, box.height, marks];
    })""")
    kinds = [p[0] for p in plots]
    assert kinds.count("line") >= 5 and kinds.count("interval") >= 5, plots
    for kind, label, width, height, marks in plots:
        assert width > 300 and height > 80 and marks > 0, (kind, label, width, height, marks)
    labels = [p[1] for p in plots]
    assert any(label.startswith("Probability of improvement") for label in labels)
    assert "Return at p=0.20 vs eps" in labels

    # a provenance link lands on its entry
    assert browser.evaluate("""(() => { const a = document.querySelector('td a[href^="#e-"]');
        a.click(); return document.querySelector(':target').id === a.getAttribute('href').slice(1); })()""")
    shot = base64.b64decode(browser.call("Page.captureScreenshot", format="png")["data"])
    assert shot[:8] == b"\x89PNG\r\n\x1a\n" and len(shot) > 20_000
    assert browser.errors() == []
    # and the check can fail: a page with a console error and an uncaught exception is caught at both
    browser.open("data:text/html,<script>console.error('seen'); null.x;</script>")
    assert len(browser.errors()) == 2 and "seen" in browser.errors()[0]
