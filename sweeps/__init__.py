"""Optuna studies over the Hydra config (loss weights and any other field)."""
