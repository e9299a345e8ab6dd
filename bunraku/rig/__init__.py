"""The Rig data model, its bundle on disk, and the pose() runtime."""

from bunraku.rig.bundle import BundleError, load, save
from bunraku.rig.model import Canvas, Layer, Mesh, Parameter, Rig, RigError, Track, validate
from bunraku.rig.pose import Pose, Poser, UnknownParameterError, pose

__all__ = [
    "BundleError", "Canvas", "Layer", "Mesh", "Parameter", "Pose", "Poser", "Rig", "RigError",
    "Track", "UnknownParameterError", "load", "pose", "save", "validate",
]
