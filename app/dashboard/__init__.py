"""The live training dashboard (``ges-drs dashboard``): a Viser web app whose training session runs the
trainer in a background thread, with the robots in 3D, live controls, plotly curves and classroom mode."""

from app.dashboard.gate import PresenterGate
from app.dashboard.server import Dashboard
from app.dashboard.session import TrainingSession

__all__ = ["Dashboard", "PresenterGate", "TrainingSession"]
