"""The classical decision-makers that commands, presets and reports name: one row each.

``intersection-gym evaluate --methods``, a preset's ``evaluate.baselines`` and ``demos.demonstrator``,
:func:`~intersection_gym.evaluation.make_decision_maker` and the report's row labels all read :data:`REGISTRY`, so
adding a decision-maker is one row here (and its class). The trained agents are named elsewhere: their variants by
the presets (:data:`intersection_gym.reproduce.preset.TRAINED_VARIANTS`), shipped agents by
:mod:`intersection_gym.agents`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

EXPERT = "expert"  # the simulator's own driver as the ego: the ADE/FDE reference of every evaluation


@dataclass(frozen=True)
class Method:
    """One decision-maker that can be named.

    :param name: what ``--methods``, ``evaluate.baselines`` and ``demos.demonstrator`` say
    :param label: its row in the report's tables
    :param entry_point: ``"module:Class"`` (as Gymnasium's registry names an env's class), built with the env's
        :class:`~intersection_gym.config.IntersectionConfig`; imported only when one is made
    :param default: evaluated when no list is given (``intersection-gym evaluate`` without ``--methods``, a preset
        without ``evaluate.baselines``)
    :param acts: it decides from the observation through the agent's actions, so it can label any state (DAgger,
        ``demos.privileged``); false for the simulator's driver, which drives the ego itself and labels only its own
        episodes
    """

    name: str
    label: str
    entry_point: str
    default: bool = True
    acts: bool = True

    def load(self) -> Any:
        """The class (or factory) that :attr:`entry_point` names."""
        module, _, attribute = self.entry_point.partition(":")
        return getattr(importlib.import_module(module), attribute)


REGISTRY: dict[str, Method] = {method.name: method for method in (
    Method("rbs", "RBS (rule-based)", "intersection_gym.baselines:RuleBasedPolicy"),
    Method("fls", "FLS (fuzzy logic)", "intersection_gym.baselines:FuzzyPolicy"),
    Method("dijkstra", "Dijkstra planner", "intersection_gym.baselines:DijkstraPolicy"),
    # evaluated on request (--methods occlusion_aware): the default set is the paper's baselines and the expert
    Method("occlusion_aware", "Occlusion-aware rule (creeps to see)",
           "intersection_gym.baselines:OcclusionAwarePolicy", default=False),
    Method(EXPERT, "Expert (SUMO driver, sees everything)", "intersection_gym.evaluation:SimulatorDriverPolicy",
           acts=False),
)}

NAMES = tuple(REGISTRY)
DEFAULT_NAMES = tuple(name for name, method in REGISTRY.items() if method.default)
ACTING_NAMES = tuple(name for name, method in REGISTRY.items() if method.acts)  # those that can label any state


def method(name: str) -> Method:
    """The registry's row ``name``.

    :raises ValueError: naming the methods there are
    """
    if name not in REGISTRY:
        raise ValueError(f"unknown method {name!r}; expected one of {list(REGISTRY)}")
    return REGISTRY[name]
