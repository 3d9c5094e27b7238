"""Moved to :mod:`humanoid_pose.run.load`; this path imports it with a DeprecationWarning
and goes in 0.3 (see :mod:`humanoid_pose._deprecated`)."""

from humanoid_pose._deprecated import moved_module

moved_module(__name__)
