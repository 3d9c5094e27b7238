"""The MJCF models, shipped inside the package as ``humanoid_pose.models``.

This folder stays at the top of the repository; ``pyproject.toml`` maps it onto the
package so that a wheel carries it and an editable install finds it (a regular
package, since editable installs do not map namespace packages inside one).
"""
