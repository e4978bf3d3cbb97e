"""FetchPush with extra blocks (the `objects` variant at test: 3 blocks; docs/envs.md).

The stock push.xml has one block, `object0`. We write a copy of it with `object1`...
next to the installed assets (includes resolved through absolute paths; nothing in the
installed package is modified) and build Gymnasium-Robotics' own MujocoFetchEnv on it with
FetchPush-v4's arguments. Reward, success and the goal concern block 0 only; the others are
dynamic obstacles placed at random on the table at every reset.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

BLOCK = """
        <body name="object{i}" pos="0.025 0.025 0.025">
            <joint name="object{i}:joint" type="free" damping="0.01"></joint>
            <geom size="0.025 0.025 0.025" type="box" condim="3" name="object{i}" material="block_mat" mass="2"></geom>
            <site name="object{i}" pos="0 0 0" size="0.02 0.02 0.02" rgba="1 0 0 1" type="sphere"></site>
        </body>
"""
MIN_SEPARATION = 0.08   # metres between block centres (and from the gripper) at reset


def _push_xml(n_objects: int) -> str:
    """Path of a push.xml variant with `n_objects` blocks (written once per process)."""
    import gymnasium_robotics

    assets = Path(gymnasium_robotics.__file__).parent / "envs" / "assets"
    src = (assets / "fetch" / "push.xml").read_text()
    src = src.replace('meshdir="../stls/fetch"', f'meshdir="{assets / "stls" / "fetch"}"')
    src = src.replace('texturedir="../textures"', f'texturedir="{assets / "textures"}"')
    for inc in ("shared.xml", "robot.xml"):
        src = src.replace(f'file="{inc}"', f'file="{assets / "fetch" / inc}"')
    extra = "".join(BLOCK.format(i=i) for i in range(1, n_objects))
    src = src.replace("\t\t<light ", extra + "\t\t<light ", 1)
    out = Path(tempfile.gettempdir()) / f"dreamsac_fetch_push_{n_objects}_{os.getpid()}.xml"
    out.write_text(src)
    return str(out)


def multi_object_push(n_objects: int, reward_type: str, size: int):
    """A FetchPush-v4 environment (unwrapped) with `n_objects` >= 2 blocks."""
    from gymnasium_robotics.envs.fetch.fetch_env import MujocoFetchEnv

    class MultiObjectPush(MujocoFetchEnv):
        def _reset_sim(self):
            super()._reset_sim()  # robot state, block 0 at random (>= 0.1 m from the gripper)
            grip = self.initial_gripper_xpos[:2]
            taken = [grip, self._utils.get_joint_qpos(self.model, self.data, "object0:joint")[:2].copy()]
            for i in range(1, n_objects):
                while True:
                    xy = grip + self.np_random.uniform(-self.obj_range, self.obj_range, size=2)
                    if all(np.linalg.norm(xy - t) >= MIN_SEPARATION for t in taken):
                        break
                taken.append(xy)
                qpos = self._utils.get_joint_qpos(self.model, self.data, f"object{i}:joint").copy()
                qpos[:2], qpos[2], qpos[3:] = xy, self.height_offset, (1.0, 0.0, 0.0, 0.0)
                self._utils.set_joint_qpos(self.model, self.data, f"object{i}:joint", qpos)
            self._mujoco.mj_forward(self.model, self.data)
            return True

    initial_qpos = {"robot0:slide0": 0.405, "robot0:slide1": 0.48, "robot0:slide2": 0.0,
                    "object0:joint": [1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0]}
    for i in range(1, n_objects):  # parked beside the table until the first reset places them
        initial_qpos[f"object{i}:joint"] = [1.25 + 0.1 * i, 0.2, 0.4, 1.0, 0.0, 0.0, 0.0]
    return MultiObjectPush(
        model_path=_push_xml(n_objects), has_object=True, block_gripper=True, n_substeps=20,
        gripper_extra_height=0.0, target_in_the_air=False, target_offset=0.0, obj_range=0.15,
        target_range=0.15, distance_threshold=0.05, initial_qpos=initial_qpos,
        reward_type=reward_type, render_mode="rgb_array", width=size, height=size)
