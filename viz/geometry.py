"""What the 3-D view draws: the vehicle's visual geoms read from the MJCF, and attitudes as quaternions.

Quaternions: qsim (and MuJoCo) use (w, x, y, z); rerun takes (x, y, z, w). Every function here says
which order it returns.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from qsim.params import SPIN

__all__ = ["Geom", "vehicle_geoms", "quat_xyzw_from_rpy", "wxyz_to_xyzw", "SPIN_COLORS"]

# +1 = counter-clockwise seen from above (rotors 1 and 3), −1 = clockwise (2 and 4); qsim.params.SPIN
SPIN_COLORS = {+1: (40, 140, 240), -1: (240, 110, 30)}


@dataclass(frozen=True)
class Geom:
    """A visual geom in the body frame K_H of the vehicle.

    kind: ``"box"``, ``"cylinder"``, ``"capsule"`` or ``"sphere"``; size: MuJoCo's (half-sizes for a box;
    radius and half-length for a cylinder or capsule; radius for a sphere) [m]; pos_B [m];
    quat_wxyz: orientation in K_H, (w, x, y, z); rgba 0-255; rotor: 1…4 for a rotor disc, else 0.
    """

    name: str
    kind: str
    size: tuple[float, ...]
    pos_B: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    rgba: tuple[int, int, int, int]
    rotor: int = 0


_KINDS = {mujoco.mjtGeom.mjGEOM_BOX: "box", mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
          mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule", mujoco.mjtGeom.mjGEOM_SPHERE: "sphere"}


def vehicle_geoms(model_path: str | Path | None = None, group: int = 2) -> list[Geom]:
    """The visual geoms (``group``, the MJCF's ``visual`` class) of the vehicle, posed in K_H at qpos0.

    Rotor geoms (in body ``rotorN``) get ``rotor = N`` and the colour of their spin direction from
    :data:`qsim.params.SPIN`, not the MJCF's rgba, so the drawing cannot disagree with the dynamics.
    Geom types other than box, cylinder, capsule and sphere are skipped.
    """
    # cached: a recording per variant would otherwise parse the MJCF each time
    return list(_vehicle_geoms(str(model_path) if model_path is not None else None, group))


@functools.lru_cache(maxsize=8)
def _vehicle_geoms(model_path: str | None, group: int) -> tuple[Geom, ...]:
    from qsim.plant.mujoco_plant import load_model

    m = load_model(model_path)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # qpos0: the frame at the origin, unrotated, so world poses are body poses
    frame = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "frame")
    p0 = d.xpos[frame].copy()
    R0 = d.xmat[frame].reshape(3, 3).copy()
    out = []
    for g in range(m.ngeom):
        kind = _KINDS.get(int(m.geom_type[g]))
        if kind is None or int(m.geom_group[g]) != group:
            continue
        body = int(m.geom_bodyid[g])
        if int(m.body_rootid[body]) != frame:  # the vehicle's tree only (not a scene's floor)
            continue
        bname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, body) or ""
        rotor = int(bname[5:]) if bname.startswith("rotor") and bname[5:].isdigit() else 0
        pos = R0.T @ (d.geom_xpos[g] - p0)
        R = R0.T @ d.geom_xmat[g].reshape(3, 3)
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, R.reshape(-1))
        if rotor:
            rgba = (*SPIN_COLORS[SPIN[rotor - 1]], 200)
        else:
            rgba = tuple(int(round(255 * c)) for c in m.geom_rgba[g])
        n = {"box": 3, "cylinder": 2, "capsule": 2, "sphere": 1}[kind]
        out.append(Geom(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}", kind,
                        tuple(float(v) for v in m.geom_size[g][:n]), tuple(float(v) for v in pos),
                        tuple(float(v) for v in q), rgba, rotor))
    return tuple(out)


def wxyz_to_xyzw(q) -> np.ndarray:
    """(…, 4) quaternions (w, x, y, z) → (x, y, z, w), rerun's order."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_xyzw_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """(n, 3) Z-Y-X angles (Φ, Θ, Ψ) [rad] → (n, 4) unit quaternions of R_t in rerun's (x, y, z, w) order.

    The vectorised form of :func:`qsim.kinematics.quat_from_rpy` (which returns (w, x, y, z)).
    """
    rpy = np.asarray(rpy, dtype=float)
    h = 0.5 * rpy
    cr, sr = np.cos(h[:, 0]), np.sin(h[:, 0])
    cp, sp = np.cos(h[:, 1]), np.sin(h[:, 1])
    cy, sy = np.cos(h[:, 2]), np.sin(h[:, 2])
    return np.stack([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ], axis=1)
