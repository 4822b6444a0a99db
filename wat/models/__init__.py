"""Models: the Predictor interface, the WAT CVAE and the evaluation action classifier."""

from wat.models.predictor import Predictor

__all__ = ["Predictor"]
