"""Exceptions raised by humanoid_pose.

One root class, :class:`HumanoidPoseError`, and specific subclasses. Errors about
bad arguments also derive from :class:`ValueError` so callers that only know the
standard library can still catch them.
"""

from __future__ import annotations

from collections.abc import Iterable


class HumanoidPoseError(Exception):
    """Root of every error this package raises on purpose."""


class InvalidKeypointsError(HumanoidPoseError, ValueError):
    """Keypoint arrays of the wrong shape, with NaNs, or degenerate."""


class UnknownNameError(HumanoidPoseError, KeyError):
    """A name (keypoint, joint, posture, source, ...) that does not exist.

    The message lists the valid choices.
    """

    def __init__(self, kind: str, name: str, choices: Iterable[str], hint: str = "") -> None:
        self.kind = kind
        self.name = name
        self.choices = sorted(choices)
        msg = f"Unknown {kind} {name!r}. Available: {', '.join(self.choices)}."
        if hint:
            msg += f" {hint}"
        self.message = msg
        super().__init__(msg)

    def __str__(self) -> str:  # KeyError would otherwise print the repr of the message.
        return self.message


class InvalidModelError(HumanoidPoseError, ValueError):
    """An MJCF model that cannot be loaded or lacks what the pipeline needs."""


class SourceError(HumanoidPoseError):
    """An image source failed (network, API, unreadable folder)."""


class EstimationError(HumanoidPoseError):
    """The 2D pose estimator could not be created or run."""


class RenderError(HumanoidPoseError):
    """No OpenGL backend works, or rendering failed."""


class InvalidFeaturesError(HumanoidPoseError, ValueError):
    """Pose feature arrays of the wrong shape, with NaNs, or too few rows."""


class RunFolderError(HumanoidPoseError, ValueError):
    """A run folder that cannot be written, or read back: a damaged or edited
    ``pose.json`` (the message names the field), an unreadable ``pose.npz``."""
