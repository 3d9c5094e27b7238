"""Images and their 2D skeletons: the pipeline's first stage.

* :mod:`~humanoid_pose.images.sources`: where the pictures of a posture come from
  (a folder, the web, COCO, the rendered library, ...);
* :mod:`~humanoid_pose.images.estimation`: BlazePose, the 2D pose estimator, and the
  :class:`~humanoid_pose.images.estimation.PoseEstimator` protocol;
  :mod:`~humanoid_pose.images.estimators` names the estimators ``learn_pose`` takes;
* :mod:`~humanoid_pose.images.detection`: one person's detected keypoints;
* :mod:`~humanoid_pose.images.extraction`: a source's images through an estimator,
  each image decoded once and skipped with a logged reason when it cannot be used;
* :mod:`~humanoid_pose.images.executors`: where extraction runs (processes, Dask);
* :mod:`~humanoid_pose.images.posedb`: the pose database that keeps every detection.

Imports only the package's base modules (errors, skeleton, cache, ...), except the
rendered library source, which draws the catalog postures on the humanoid
(tests/test_layers.py lists that exception).
"""
