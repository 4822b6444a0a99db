"""Baselines (Action2Motion, ACTOR, DLow) adapted to action-driven prediction behind the Predictor interface."""
