"""The robot: a humanoid in MuJoCo, driven into a pose and judged in physics.

* :mod:`~humanoid_pose.robot.humanoid`: :class:`~humanoid_pose.robot.humanoid.Humanoid`,
  a compiled model with its keypoint sites, feet and joint ranges;
  :mod:`~humanoid_pose.robot.model` builds one from a robot map;
* :mod:`~humanoid_pose.robot.registry`: the robots by name (built-in map files, user
  map files), with :mod:`~humanoid_pose.robot.mapfile` (the map format),
  :mod:`~humanoid_pose.robot.fetch` (robots fetched from a registry wheel) and
  :mod:`~humanoid_pose.robot.licences`;
* :mod:`~humanoid_pose.robot.catalog`: the named postures and their supports;
* :mod:`~humanoid_pose.robot.retarget`: mink IK from a 3D skeleton to joint angles;
* :mod:`~humanoid_pose.robot.support`: support polygons and the signed margin of a
  point in them; :mod:`~humanoid_pose.robot.floor`: floor contacts by body part;
* :mod:`~humanoid_pose.robot.motion` and :mod:`~humanoid_pose.robot.floor_motion`:
  the planned motion from standing into the pose;
* :mod:`~humanoid_pose.robot.controller` and :mod:`~humanoid_pose.robot.servos`:
  the balance controller and the position servos;
* :mod:`~humanoid_pose.robot.physics`: the simulation and its verdict;
  :mod:`~humanoid_pose.robot.pose_repair` and
  :mod:`~humanoid_pose.robot.balance_report` around it.

Imports the lifting stage's data types and the layers below it.
"""
