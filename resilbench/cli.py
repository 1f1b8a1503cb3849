"""The ``resilbench`` command line: a thin layer over the library.

Every command parses its arguments, calls one library function and prints the
result. User errors become one line on stderr and a non-zero exit code.
"""

from __future__ import annotations

import json
import sys
from typing import Any

import click

from resilbench.version import __version__
from resilbench.errors import ResilbenchError
from resilbench.harness.protocol import DEFAULT_PROTOCOL

EXAMPLES = """
\b
Examples:
  resilbench run                                   # DQN on CartPole-v0, 20% i.i.d. black-out
  resilbench run --agent ciq --interference fgsm   # CIQ under FGSM attack
  resilbench run --agent ciq --interference fgsm --seeds 10 -o lr=1e-3 -i eps=0.2
  resilbench list agents --json
  resilbench leaderboard build runs/               # entries need the protocol's 10 seeds
  resilbench sweep main-table --dry-run            # a shipped grid: its cells and estimated time
"""

BUILTIN_COMMANDS = ("list", "run", "sweep", "compare", "leaderboard", "inspect", "new-plugin")


class LazyGroup(click.Group):
    """A group whose plugin subcommands load only when one is asked for by name.

    ``resilbench --help`` lists the built-in commands without loading plugins;
    an unknown command name triggers plugin loading and ``register_commands``.
    """

    _plugins_added = False

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        command = super().get_command(ctx, cmd_name)
        if command is None and not self._plugins_added:
            self._plugins_added = True
            from resilbench.plugins import get_plugins

            get_plugins().register_commands(self)
            command = super().get_command(ctx, cmd_name)
        return command


def _fail(exc: ResilbenchError) -> None:
    from resilbench.results import shorten

    raise click.ClickException(shorten(str(exc), 400) if str(exc) else type(exc).__name__)


class Main(LazyGroup):
    """The root group: user errors, click's usage errors included, end as one ``Error: ...`` line on stderr."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except ResilbenchError as exc:
            _fail(exc)

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        from resilbench.results import shorten

        try:
            code = super().main(*args, standalone_mode=False, **kwargs)
        except click.ClickException as exc:  # click prints usage errors over several lines: one is enough
            hint = ""
            if isinstance(exc, click.UsageError) and exc.ctx is not None:
                hint = f" (see '{exc.ctx.command_path} --help')"
            click.echo(f"Error: {shorten(exc.format_message(), 400)}{hint}", err=True)
            sys.exit(exc.exit_code)
        except click.Abort:
            click.echo("Aborted!", err=True)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)


@click.group(cls=Main, epilog=EXAMPLES, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="resilbench")
def cli() -> None:
    """resilbench: how well do RL agents withstand observational interference?

    Black-outs, frozen frames, Gaussian noise, FGSM/PGD attacks and their
    mixtures, on any Gymnasium env, with the CIQ agent (Yang et al., AAAI 2022),
    its baselines and the paper's metrics.
    """


def _print_json(data: Any) -> None:
    click.echo(json.dumps(data, indent=2, sort_keys=False))


@cli.command("list")
@click.argument("kind", type=click.Choice(["envs", "interferences", "agents", "plugins"]))
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def list_command(kind: str, as_json: bool) -> None:
    """List installed envs, interferences, agents or plugins."""
    from resilbench import catalog

    rows = catalog.describe(kind)
    if as_json:
        _print_json(rows)
    else:
        catalog.print_table(kind, rows)


def _parse_list(raw: str | None, kind: type, flag: str) -> tuple[Any, ...] | None:
    if raw is None:
        return None
    try:
        return tuple(kind(item.strip()) for item in raw.split(",") if item.strip())
    except ValueError:
        raise ResilbenchError(f"{flag} takes a comma-separated list, got {raw!r}") from None


@cli.command()
@click.option("--env", "env_id", default="cartpole-v0", show_default=True, help="Environment id (the paper's Env1 by default).")
@click.option("--agent", "agent_id", default="dqn", show_default=True, help="Agent id.")
@click.option("--interference", "interference_id", default="blackout", show_default=True,
              help="Training and test interference type; a comma-separated list trains one run per type in one batched model.")
@click.option("--level", type=float, default=None, help="Training interference probability in [0, 1] (protocol default: 0.2).")
@click.option("--test-interference", default=None, help="Test on another interference type (transfer); default: the training type.")
@click.option("--seed", type=int, default=0, show_default=True, help="First seed.")
@click.option("--seeds", "n_seeds", type=int, default=None, help="Number of seeds, trained in one batched model (protocol default).")
@click.option("--protocol", "protocol_id", default=DEFAULT_PROTOCOL, show_default=True,
              help="Benchmark protocol (docs/protocol.md).")
@click.option("--out", "out_dir", default="runs", show_default=True, type=click.Path(file_okay=False), help="Where run directories go.")
@click.option("-o", "agent_options", multiple=True, metavar="KEY=VALUE", help="Agent option (repeatable).")
@click.option("-i", "interference_options", multiple=True, metavar="KEY=VALUE", help="Interference option (repeatable).")
@click.option("-e", "env_options", multiple=True, metavar="KEY=VALUE", help="Env option, e.g. -e discretize=bins3 (repeatable).")
@click.option("--record", "record", default=None, is_flag=False, flag_value="", metavar="[PATH.rrd]",
              help="Record evaluation episodes to a rerun file (default <run dir>/rollouts.rrd).")
@click.option("--record-episodes", default=1, show_default=True, help="Evaluation episodes to record per condition and seed.")
@click.option("--record-seeds", default=None, metavar="S1,S2", help="Record only these seeds (default: all).")
@click.option("--record-conditions", default=None, metavar="C1,C2", help="Record only these test conditions, e.g. p=0.20,markov.")
@click.option("--record-saliency", is_flag=True, help="Log a perturbation saliency map over pixel frames (slow).")
@click.option("--record-jpeg", "record_jpeg", type=click.IntRange(1, 100), default=None, metavar="Q",
              help="JPEG-compress recorded pixel frames at quality Q.")
@click.option("--shared-parameters", is_flag=True, help="Multi-agent envs: one learner per seed shared by all agents.")
@click.option("--eps-sweep", is_flag=True,
              help="Also budget curves: return, AC-Rate and detection vs the test attack's eps (docs/interference.md).")
@click.option("--eps-grid", default=None, metavar="E1,E2", help="The sweep's eps values (implies --eps-sweep).")
@click.option("--eps-levels", default=None, metavar="P1,P2",
              help="The sweep's interference levels (implies --eps-sweep; default 1 and the protocol's).")
@click.option("--fresh", is_flag=True, help="Recompute every seed, even those already finished on disk.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def run(env_id: str, agent_id: str, interference_id: str, level: float | None, test_interference: str | None,
        seed: int, n_seeds: int | None, protocol_id: str, out_dir: str, agent_options: tuple[str, ...],
        interference_options: tuple[str, ...], env_options: tuple[str, ...], record: str | None,
        record_episodes: int, record_seeds: str | None, record_conditions: str | None, record_saliency: bool,
        record_jpeg: int | None, shared_parameters: bool, eps_sweep: bool, eps_grid: str | None,
        eps_levels: str | None, fresh: bool, quiet: bool) -> None:
    """Train an agent under interference and evaluate it with a benchmark protocol.

    Writes <out>/<run>/results.json (schema-validated) and prints a table of
    return per test level, CLEVER-Q, AC-Rate and label accuracy. Rerunning the
    same command reuses the seeds that already finished with the same config
    and the same code (it says which); --fresh recomputes them.
    """
    from resilbench.harness.report import print_summary
    from resilbench.harness.run import RunRequest, run_benchmarks
    from resilbench.options import parse_assignments

    kinds = [k.strip() for k in interference_id.split(",")]
    if not all(kinds):
        raise ResilbenchError(f"--interference: empty type in {interference_id!r}")
    if len(kinds) > 1 and record:
        raise ResilbenchError("--record PATH names one file: with several interference types use --record alone "
                          "(each run records into its own directory)")
    requests = [
        RunRequest(
            env_id=env_id,
            agent_id=agent_id,
            interference_id=kind,
            level=level,
            test_interference_id=test_interference,
            first_seed=seed,
            n_seeds=n_seeds,
            protocol_id=protocol_id,
            out_dir=out_dir,
            agent_options=parse_assignments(agent_options, "-o"),
            interference_options=parse_assignments(interference_options, "-i"),
            env_options=parse_assignments(env_options, "-e"),
            record=record,
            record_episodes=record_episodes,
            record_seeds=_parse_list(record_seeds, int, "--record-seeds"),
            record_conditions=_parse_list(record_conditions, str, "--record-conditions"),
            record_saliency=record_saliency,
            record_jpeg_quality=record_jpeg,
            shared_parameters=shared_parameters,
            eps_sweep=eps_sweep,
            eps_grid=_parse_list(eps_grid, float, "--eps-grid"),
            eps_levels=_parse_list(eps_levels, float, "--eps-levels"),
        )
        for kind in kinds
    ]
    results = run_benchmarks(requests, progress=not quiet, fresh=fresh, notify=lambda line: click.echo(line, err=True))
    for result in results:
        print_summary(result)
    if any(result.document["status"] != "ok" for result in results):
        sys.exit(1)


@cli.command()
@click.argument("grid")
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False),
              help="Where run directories go (default: the grid's out).")
@click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local: a process pool on this machine; ray: Ray tasks (pip install 'resilbench[ray]').")
@click.option("--workers", type=click.IntRange(min=1), default=None, help="Cells at once (default: one per core).")
@click.option("--address", default=None, help="A Ray cluster to run on (with --executor ray; default: start one here).")
@click.option("--retries", type=click.IntRange(min=0), default=2, show_default=True,
              help="Runs again a cell whose worker died, at most this many times.")
@click.option("--dry-run", is_flag=True, help="List the cells, what is done and the estimated time; run nothing.")
@click.option("--json", "as_json", is_flag=True, help="With --dry-run: print the plan as JSON.")
@click.option("--quiet", is_flag=True, help="No progress.")
def sweep(grid: str, out_dir: str | None, executor: str, workers: int | None, address: str | None, retries: int,
          dry_run: bool, as_json: bool, quiet: bool) -> None:
    """Run a grid of runs: a TOML file (docs/sweeps.md), or the name of a shipped grid (e.g. main-table).

    Cells that differ only in seeds, interference type or level train as one
    batched model. Finished cells are verified and skipped, so a stopped sweep
    resumes where it was; at the end the leaderboards of the grid's results are
    built under <out>/leaderboards.
    """
    from resilbench import sweep as sweeps

    if dry_run:
        plan = sweeps.plan_sweep(grid, out_dir, workers)
        if as_json:
            _print_json(plan.to_dict())
        else:
            from resilbench.sweep.display import print_plan

            print_plan(plan)
        return
    report = sweeps.run_sweep(grid, out=out_dir, executor=executor, workers=workers, address=address,
                              retries=retries, progress=not quiet, notify=lambda line: click.echo(line, err=True))
    if report.failed:
        raise click.ClickException(f"{len(report.failed)} of {len(report.outcomes)} cells failed (listed above)")


@cli.command()
@click.argument("run_a", type=click.Path(exists=True))
@click.argument("run_b", type=click.Path(exists=True))
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def compare(run_a: str, run_b: str, as_json: bool) -> None:
    """Compare two runs (run directories or results.json) seed by seed: paired differences, P(A > B)."""
    from resilbench.compare import compare as compare_runs
    from resilbench.compare import load_result, print_comparison

    result = compare_runs(load_result(run_a), load_result(run_b))
    if as_json:
        _print_json(result)
    else:
        print_comparison(result)


@cli.group()
def leaderboard() -> None:
    """Build, validate, show and render leaderboards from result files."""


@leaderboard.command("build")
@click.argument("results", nargs=-1, type=click.Path(exists=True))
@click.option("--out", "out_dir", default="leaderboards", show_default=True, type=click.Path(file_okay=False))
@click.option("--merge", is_flag=True, help="Keep the entries an existing leaderboard holds that these results do not "
              "replace (without it, a build that would drop entries stops).")
def leaderboard_build(results: tuple[str, ...], out_dir: str, merge: bool) -> None:
    """Aggregate results.json files (or run directories) into leaderboards/<protocol>/<env>.json."""
    from resilbench import leaderboard as lb

    for path in lb.build(list(results) or ["runs"], out_dir, report=lambda line: click.echo(line, err=True),
                         merge=merge):
        click.echo(f"wrote {path}")


@leaderboard.command("validate")
@click.argument("paths", nargs=-1, type=click.Path(exists=True))
def leaderboard_validate(paths: tuple[str, ...]) -> None:
    """Check leaderboard files: schema, provenance, seeds, protocol, config hashes."""
    from resilbench import leaderboard as lb

    problems = lb.validate_paths(list(paths) or ["leaderboards"])
    for problem in problems:  # the report, on stdout; the verdict, one line on stderr
        click.echo(problem)
    if problems:
        raise click.ClickException(f"{len(problems)} problem(s) found")
    click.echo("ok")


@leaderboard.command("verify")
@click.argument("paths", nargs=-1, type=click.Path(exists=True))
@click.option("--rerun", "k", type=int, required=True, metavar="K",
              help="How many seeds to run again, drawn at random (with --cheapest: how many entries).")
@click.option("--cheapest", is_flag=True,
              help="Draw K entries and run each one's cheapest seed again (the fewest training env steps).")
@click.option("--seed", "draw_seed", type=int, default=0, show_default=True, help="Seed of the draw.")
@click.option("--rtol", type=float, default=0.0, show_default=True,
              help="Relative tolerance for every number (0: exact, the same-machine check).")
@click.option("--ate-atol", type=float, default=None, metavar="A",
              help="Absolute tolerance for the treatment effects (ATE), which follow the process's floating-point "
                   "history under gradient attacks (docs/results.md).")
@click.option("--quiet", is_flag=True, help="No progress bars.")
def leaderboard_verify(paths: tuple[str, ...], k: int, cheapest: bool, draw_seed: int, rtol: float,
                       ate_atol: float | None, quiet: bool) -> None:
    """Run K seeds of the leaderboards' entries again from their recorded requests and compare the numbers."""
    from resilbench.harness.verify import verify

    checks = verify(list(paths) or ["leaderboards"], k, seed=draw_seed, rtol=rtol, progress=not quiet,
                    cheapest=cheapest, ate_atol=ate_atol)
    for check in checks:
        click.echo(str(check))
    failed = [c for c in checks if not c.ok]
    if failed:
        raise click.ClickException(f"{len(failed)} of {len(checks)} re-run seeds did not reproduce")


@leaderboard.command("render")
@click.argument("out_dir", metavar="OUT", type=click.Path(file_okay=False))
@click.argument("paths", nargs=-1, type=click.Path(exists=True))
@click.option("--reference", default=None, metavar="AGENT",
              help="The agent the probabilities of improvement compare the others with (default: each section's top).")
@click.option("--validate", "check", is_flag=True, help="Run leaderboard validate first and stop at a problem.")
def leaderboard_render(out_dir: str, paths: tuple[str, ...], reference: str | None, check: bool) -> None:
    """Write a static site of the leaderboards (default: leaderboards/) to OUT: OUT/index.html opens it."""
    from resilbench.site import render

    rendered = render(list(paths) or ["leaderboards"], out_dir, reference=reference, validate=check)
    click.echo(f"wrote {len(rendered.files)} pages ({rendered.boards} leaderboards, {rendered.entries} entries, "
               f"{rendered.bytes / 1024:.0f} KiB) to {rendered.out_dir}; open {rendered.out_dir / 'index.html'}")


@leaderboard.command("show")
@click.argument("path", type=click.Path(exists=True))
def leaderboard_show(path: str) -> None:
    """Print a leaderboard as a table."""
    from resilbench import leaderboard as lb

    lb.show(path)


@cli.command()
@click.argument("target", type=click.Path(exists=True))
def inspect(target: str) -> None:
    """Open a recorded run (RUN_DIR or FILE.rrd) in the rerun viewer, or summarise it headless."""
    from resilbench.recording.inspection import inspect_recording

    inspect_recording(target)


@cli.command("new-plugin")
@click.argument("name")
@click.option("--kind", "kinds", multiple=True, required=True,
              type=click.Choice(["env", "interference", "agent", "command"]),
              help="A component to start from (repeatable: --kind env --kind agent).")
@click.option("--dir", "directory", default=".", show_default=True, type=click.Path(file_okay=False),
              help="Where the package folder resilbench-NAME goes.")
def new_plugin(name: str, kinds: tuple[str, ...], directory: str) -> None:
    """Write a new plugin package, resilbench-NAME, that passes its own conformance tests (see docs/plugins.md)."""
    from resilbench.scaffold import new_plugin as scaffold

    root = scaffold(name, kinds, directory)
    click.echo(f"wrote {root}: pip install -e {root}, then pytest {root}")


def main() -> None:
    from resilbench.plugins import show_plugin_warnings_as_lines

    show_plugin_warnings_as_lines()
    cli(prog_name="resilbench")


if __name__ == "__main__":
    main()
