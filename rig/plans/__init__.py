"""Experiment plans: generators of messages that say what to do; ``rig.run.engine`` does it."""

from rig.config.plan import TobPlanConfig, load_tob_plan_config
from rig.plans.messages import StepSpec
from rig.plans.tob import plan_steps, tob_plan

__all__ = ["StepSpec", "TobPlanConfig", "load_tob_plan_config", "plan_steps", "tob_plan"]
