"""Pictures: the humanoid drawn off-screen (EGL or OSMesa) and the report's figures.

* :mod:`~humanoid_pose.pictures.camera`: the camera that looks at the humanoid;
* :mod:`~humanoid_pose.pictures.render`: stills and the video of a trajectory;
* :mod:`~humanoid_pose.pictures.figures`: the report's figures, each a pure function
  from arrays to a PNG file (matplotlib's ``Figure``, never pyplot's global state).
"""
