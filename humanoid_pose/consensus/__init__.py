"""The consensus: which detected poses agree, and the pose they agree on (section 4).

* :mod:`~humanoid_pose.consensus.silhouette`: silhouettes of a split, and the
  squared-Euclidean closed form;
* :mod:`~humanoid_pose.consensus.unimodality`: whether a split cuts one posture in
  two (G-means);
* :mod:`~humanoid_pose.consensus.clustering`: hierarchical binary k-means, the
  paper's Figure 5;
* :mod:`~humanoid_pose.consensus.mirror_alignment`: mirror images brought to one
  handedness;
* :mod:`~humanoid_pose.consensus.approximate`: the approximate (per-joint median)
  pose of a cluster;
* :mod:`~humanoid_pose.consensus.joint_angles`: the consensus set's check of how its
  members' joints bend in 3D (another posture's shape taken out);
* :mod:`~humanoid_pose.consensus.find`: the whole step as one call,
  :func:`~humanoid_pose.consensus.find.find_consensus`.

Imports the images stage's data types and the base modules, nothing above.
"""

from humanoid_pose._deprecated import moved_names

__all__: list[str] = []

# Before 0.2 ``humanoid_pose.consensus`` was the module now at consensus.find.
__getattr__ = moved_names(
    __name__,
    {
        name: "humanoid_pose.consensus.find"
        for name in (
            "DEFAULT_RADIUS_FACTOR",
            "DEFAULT_RIVAL_RATIO",
            "DEFAULT_SWAP_MARGIN",
            "ConsensusResult",
            "LevelScores",
            "SideChoice",
            "find_consensus",
            "canonicalize_sides",
            "purity_recall",
        )
    },
)
