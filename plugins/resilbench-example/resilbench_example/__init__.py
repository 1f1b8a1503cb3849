"""Hook implementations: this module is the plugin's entry point and stays light.

The components themselves live in submodules named by lazy ``"module:attr"``
entry points, imported only when used.
"""

from __future__ import annotations

from resilbench import AgentSpec, EnvSpec, InterferenceSpec, hookimpl


@hookimpl
def register_envs(register):
    register(EnvSpec(
        id="example/corridor-v0",
        entry_point="resilbench_example.corridor:Corridor",
        description="A 1-D corridor of 8 cells: walk right to the goal (+1)",
        observation="vector",
        action_space="discrete",
        target=0.9,
        frame_stack=2,
        max_episode_steps=30,
        family="example",
        agent_defaults={"hidden": [16, 16], "buffer_size": 2000, "batch_size": 16},
        obs_names=("position", "goal_distance"),
    ))


@hookimpl
def register_interferences(register):
    register(InterferenceSpec(
        id="example/dropout-v0",
        entry_point="resilbench_example.dropout:SensorDropout",
        description="Each observation dimension independently reads 0 with probability `rate`",
        params={"rate": 0.5},
    ))


@hookimpl
def register_agents(register):
    register(AgentSpec(
        id="example/random-v0",
        entry_point="resilbench_example.random_agent:RandomAgent",
        description="Uniform random actions (a floor for every other agent)",
    ))


@hookimpl
def register_commands(cli):
    import click

    @cli.command("example-info")
    def example_info():
        """Show what the resilbench-example plugin registered."""
        click.echo("resilbench-example: example/corridor-v0, example/dropout-v0, example/random-v0")
