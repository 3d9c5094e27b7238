"""Licence texts this package ships for fetched models whose source lacks them.

The Unitree G1 MJCF and meshes are BSD-3-Clause (Unitree Robotics), but neither
the pinned ``mjlab==1.6.0`` wheel nor its source distribution carries that text
(each has only mjlab's own Apache-2.0 ``LICENSE``). The BSD-3-Clause licence asks
that a redistribution reproduce the copyright notice, the conditions and the
disclaimer, so :func:`humanoid_pose.robot.registry.fetch_robot` writes the text below
beside the fetched files (``LICENSE-unitree_g1``) and ``PROVENANCE.json`` says
that this package supplied it.
"""

from __future__ import annotations

__all__ = ["UNITREE_G1_LICENSE", "UNITREE_G1_LICENSE_ORIGIN"]

UNITREE_G1_LICENSE = """\
BSD 3-Clause License

Copyright (c) 2016-2022 HangZhou YuShu TECHNOLOGY CO.,LTD. ("Unitree Robotics")
All rights reserved.

Redistribution and use in source and binary forms, with or without
modification, are permitted provided that the following conditions are met:

* Redistributions of source code must retain the above copyright notice, this
  list of conditions and the following disclaimer.

* Redistributions in binary form must reproduce the above copyright notice,
  this list of conditions and the following disclaimer in the documentation
  and/or other materials provided with the distribution.

* Neither the name of the copyright holder nor the names of its
  contributors may be used to endorse or promote products derived from
  this software without specific prior written permission.

THIS SOFTWARE IS PROVIDED BY THE COPYRIGHT HOLDERS AND CONTRIBUTORS "AS IS"
AND ANY EXPRESS OR IMPLIED WARRANTIES, INCLUDING, BUT NOT LIMITED TO, THE
IMPLIED WARRANTIES OF MERCHANTABILITY AND FITNESS FOR A PARTICULAR PURPOSE ARE
DISCLAIMED. IN NO EVENT SHALL THE COPYRIGHT HOLDER OR CONTRIBUTORS BE LIABLE
FOR ANY DIRECT, INDIRECT, INCIDENTAL, SPECIAL, EXEMPLARY, OR CONSEQUENTIAL
DAMAGES (INCLUDING, BUT NOT LIMITED TO, PROCUREMENT OF SUBSTITUTE GOODS OR
SERVICES; LOSS OF USE, DATA, OR PROFITS; OR BUSINESS INTERRUPTION) HOWEVER
CAUSED AND ON ANY THEORY OF LIABILITY, WHETHER IN CONTRACT, STRICT LIABILITY,
OR TORT (INCLUDING NEGLIGENCE OR OTHERWISE) ARISING IN ANY WAY OUT OF THE USE
OF THIS SOFTWARE, EVEN IF ADVISED OF THE POSSIBILITY OF SUCH DAMAGE.
"""
"""The BSD-3-Clause text with Unitree Robotics' copyright line, as Unitree publishes
it with its robot descriptions (unitree_ros, whose g1_description the G1 MJCF
derives from) and MuJoCo Menagerie republishes it for unitree_g1."""

UNITREE_G1_LICENSE_ORIGIN = (
    "shipped by humanoid-pose (humanoid_pose/robot/licences.py), not fetched: the "
    "BSD-3-Clause text with Unitree Robotics' copyright line as published with Unitree's "
    "g1_description (unitree_ros) and MuJoCo Menagerie's unitree_g1; neither the mjlab 1.6.0 "
    "wheel nor its sdist carries it"
)
