"""Wrappers that project any policy's action through the DCBF QP before it reaches the world."""

from shields.safety_shield import DEFAULT_MODE, ParallelSafetyShield, SafetyShield, shield_config

__all__ = ["SafetyShield", "ParallelSafetyShield", "DEFAULT_MODE", "shield_config"]
