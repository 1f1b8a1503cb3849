"""Protocol ciq-aaai22-v3: ciq-aaai22-v2 with measured per-env budgets for the gradient attacks."""

from __future__ import annotations

import dataclasses

import pytest

from resilbench.harness.protocol import get_protocol
from resilbench.harness.request import RunRequest, resolve


def _resolved(protocol, kind="fgsm-v0", env="cartpole-v0", test=None, **options):
    return resolve(RunRequest(env_id=env, agent_id="dqn", interference_id=kind, test_interference_id=test,
                              protocol_id=protocol, n_seeds=2, interference_options=options))


def test_v3_is_v2_with_attack_budgets_only():
    v2, v3 = get_protocol("ciq-aaai22-v2"), get_protocol("ciq-aaai22-v3")
    assert v3.attack_eps == {"cartpole-v0": 1.0}
    assert dataclasses.replace(v3, id=v2.id, description=v2.description, attack_eps={}) == v2


def test_older_protocols_record_what_they_always_recorded():
    for name in ("ciq-aaai22-v1", "ciq-aaai22-v2", "ciq-fixed-budget-v1", "smoke-v1", "smoke-v2"):
        assert "attack_eps" not in get_protocol(name).to_dict(), name
    assert get_protocol("ciq-aaai22-v3").to_dict()["attack_eps"] == {"cartpole-v0": 1.0}


@pytest.mark.parametrize("kind", ["fgsm-v0", "pgd-v1", "adaptive-pgd-v1", "evasion-v0", "worst-case-v0", "paad-v0"])
def test_v3_gives_every_gradient_attack_on_cartpole_its_budget(kind):
    v3 = _resolved("ciq-aaai22-v3", kind)
    assert v3.config["interference"]["train"]["options"]["eps"] == 1.0
    assert v3.config["interference"]["test"]["options"]["eps"] == 1.0
    v2 = _resolved("ciq-aaai22-v2", kind)
    assert v2.config["interference"]["train"]["options"]["eps"] is None, "v2 keeps the attack's own default (0.1 std)"


def test_a_mixture_gives_the_budget_to_its_gradient_components():
    """As -i eps=1 would: the FGSM part of CIQ-MI's mixture gets it, the Gaussian part takes no eps."""
    v3 = _resolved("ciq-aaai22-v3", "mixture-v0")
    explicit = _resolved("ciq-aaai22-v2", "mixture-v0", eps="1")
    assert v3.config["interference"] == explicit.config["interference"]
    assert v3.config["interference"] != _resolved("ciq-aaai22-v2", "mixture-v0").config["interference"]
    no_eps = _resolved("ciq-aaai22-v3", "mixture-v0", components=["gaussian-v0", "blackout-v0"])
    assert no_eps.config["interference"] == _resolved("ciq-aaai22-v2", "mixture-v0",
                                                      components=["gaussian-v0", "blackout-v0"]).config["interference"]


def test_under_v3_the_default_is_what_an_explicit_eps_gives():
    """Numbers under v3 are v2's with -i eps=1: the interference options are the same."""
    v3 = _resolved("ciq-aaai22-v3", "fgsm-v0", test="pgd-v1")
    v2 = _resolved("ciq-aaai22-v2", "fgsm-v0", test="pgd-v1", eps="1")
    assert v3.config["interference"] == v2.config["interference"]


def test_an_explicit_eps_wins_and_other_types_and_envs_are_untouched():
    assert _resolved("ciq-aaai22-v3", "fgsm-v0", eps="0.3").config["interference"]["train"]["options"]["eps"] == 0.3
    blackout = _resolved("ciq-aaai22-v3", "blackout-v0").config["interference"]["train"]["options"]
    assert "eps" not in blackout
    gaussian = _resolved("ciq-aaai22-v3", "gaussian-v0").config["interference"]["train"]["options"]
    assert gaussian == _resolved("ciq-aaai22-v2", "gaussian-v0").config["interference"]["train"]["options"]
    other = _resolved("ciq-aaai22-v3", "fgsm-v0", env="cartpole-v1").config["interference"]["train"]["options"]
    assert other["eps"] is None, "an env not measured keeps the attack's own default"
