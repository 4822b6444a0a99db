"""Models: the Predictor interface, the WAT CVAE and the evaluation action classifier."""

from wat.models.classifier import ActionClassifier
from wat.models.predictor import Predictor

__all__ = ["ActionClassifier", "Predictor"]
