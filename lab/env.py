"""Kept for existing imports: the Gymnasium environments live in :mod:`lab.envs` (one per file)."""

from lab.envs.soccer import OBSERVATIONS, SoccerEnv

__all__ = ["OBSERVATIONS", "SoccerEnv"]
