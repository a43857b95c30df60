"""Serial (or tree-shaped) manipulators from a URDF file, through Pinocchio.

:class:`UrdfRobot` parses a URDF with ``pinocchio.buildModelFromUrdf``, locks the joints it is
asked to (``pinocchio.buildReducedModel``: a gripper's fingers become part of the hand),
and packs the joint placements, axes and link inertias into the arrays of the compiled tree
kernels (:mod:`ftoc.robots.tree`, robot kind ``KIND_TREE``).  Fixed URDF joints are merged
into their parent bodies by Pinocchio; the remaining joints must be revolute, continuous or
prismatic.  The generalised coordinate of a continuous joint is its angle (Pinocchio uses
``(cos, sin)``; see :meth:`UrdfRobot.pinocchio_configuration`).

Pinocchio (PyPI ``pin``) is needed to *build* a model, not to evaluate it: evaluation is the
compiled kernels'.
"""

from __future__ import annotations

import math
import os
import sysconfig
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ftoc.errors import ScenarioError
from ftoc.robots.base import RobotModel
from ftoc.robots.model import KIND_TREE
from ftoc.robots.tree import (
    FP_COM,
    FP_EE,
    FP_GRAVITY,
    FP_HEAD,
    FP_INERTIA,
    FP_MASS,
    FP_P0,
    FP_R0,
    FP_STRIDE,
    IP_EE,
    IP_HEAD,
    IP_N,
    JOINT_PRISMATIC,
    JOINT_REVOLUTE,
    TREE_MAX_JOINTS,
)
from ftoc.schema import Table, building, number, string

# Pinocchio joint models the tree kernels support, by revolute / prismatic.
_REVOLUTE = {
    "JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned",
    "JointModelRUBX", "JointModelRUBY", "JointModelRUBZ",
    "JointModelRevoluteUnboundedUnaligned",
}
_PRISMATIC = {"JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned"}


def _pinocchio(feature: str = "UrdfRobot (a URDF robot)"):
    from ftoc._optional import require

    pinocchio = require("pinocchio", "urdf", feature)
    return pinocchio


def example_robot_data_relative(path: str | os.PathLike) -> str | None:
    """The path of ``path`` below an installed example-robot-data ``robots`` folder, or None."""
    parts = Path(path).resolve().parts
    for i in range(len(parts) - 2):
        if parts[i] == "example-robot-data" and parts[i + 1] == "robots":
            return "/".join(parts[i + 2:])
    return None


def example_robot_data_path(relative: str | os.PathLike) -> Path:
    """Absolute path of a file of the ``example-robot-data`` package.

    Parameters
    ----------
    relative : path below the package's ``robots`` directory, e.g.
        ``"panda_description/urdf/panda.urdf"`` or ``"ur_description/urdf/ur5_robot.urdf"``.

    Returns
    -------
    Path to the existing file.

    Raises
    ------
    FileNotFoundError
        If no installed copy of example-robot-data has that file (the message lists the
        directories searched).  The PyPI package (``pip install example-robot-data``) installs
        under ``<site-packages>/cmeel.prefix/share/example-robot-data/robots``; robotpkg and
        conda installs are found through ``$EXAMPLE_ROBOT_DATA_MODEL_DIR`` or the usual
        prefixes.
    """
    rel = Path(relative)
    roots: list[Path] = []
    env = os.environ.get("EXAMPLE_ROBOT_DATA_MODEL_DIR")
    if env:
        roots.append(Path(env))
    for key in ("purelib", "platlib"):
        roots.append(Path(sysconfig.get_paths()[key]) / "cmeel.prefix" / "share"
                     / "example-robot-data" / "robots")
    for prefix in (os.environ.get("CONDA_PREFIX"), "/opt/openrobots", "/usr/local", "/usr"):
        if prefix:
            roots.append(Path(prefix) / "share" / "example-robot-data" / "robots")
    seen: list[Path] = []
    for root in roots:
        if root in seen:
            continue
        seen.append(root)
        cand = root / rel
        if cand.is_file():
            return cand
    raise FileNotFoundError(
        f"example-robot-data file {str(rel)!r} not found (pip install example-robot-data); "
        f"searched: {', '.join(str(r) for r in seen)}")


def _axis_frame(axis: np.ndarray) -> np.ndarray:
    """A proper rotation P whose third column is the unit vector along ``axis`` (P e_z = axis)."""
    z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    # x: perpendicular to z, as close to e_x as possible when z is (anti)parallel to e_z
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 1.0 - 1e-9 else np.array([1.0, 0.0, 0.0])
    x -= np.dot(x, z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


@dataclass(frozen=True)
class UrdfRobot(RobotModel):
    """A manipulator parsed from a URDF (robot kind ``KIND_TREE``); immutable.

    Build it with :meth:`from_urdf` (same arguments).

    Parameters
    ----------
    path : the URDF file.
    ee_frame : name of the Pinocchio frame (a URDF link or joint) whose origin is the end
        effector; ``None`` takes the last frame of the (reduced) model, which for
        example-robot-data's arms is the tool frame (``panda_hand_tcp``, ``tool0``).
    locked_joints : names of joints to lock (remove from the model), e.g. gripper fingers.
    locked_positions : their positions (a sequence in the order of ``locked_joints``, or a
        mapping name -> position); ``None`` locks them at Pinocchio's neutral configuration
        (zero).  Angles for revolute/continuous joints, metres for prismatic ones.
    payload : point mass (kg, >= 0) at the end-effector frame origin (not scaled; no effect
        if that frame is on the fixed base).
    mass_scale : factor (> 0) applied to the mass and rotational inertia of every link.
    """

    path: str
    ee_frame: str | None = None
    locked_joints: tuple[str, ...] = ()
    locked_positions: tuple[float, ...] | None = None
    payload: float = 0.0
    mass_scale: float = 1.0
    _ip: np.ndarray = field(init=False, repr=False, compare=False)
    _fp: np.ndarray = field(init=False, repr=False, compare=False)
    _pin: tuple = field(init=False, repr=False, compare=False)  # (model, frame id)
    _info: dict = field(init=False, repr=False, compare=False)

    # -- construction ------------------------------------------------------------------
    @classmethod
    def from_urdf(cls, path: str | os.PathLike, ee_frame: str | None = None,
                  locked_joints: Sequence[str] = (),
                  locked_positions: Sequence[float] | Mapping[str, float] | None = None,
                  payload: float = 0.0, mass_scale: float = 1.0) -> UrdfRobot:
        """Parse ``path`` and build the model (see the class docstring for the arguments).

        Raises
        ------
        FileNotFoundError
            If ``path`` is not a file.
        ValueError
            If the URDF cannot be parsed, ``ee_frame`` or a locked joint is unknown, a
            remaining joint is neither revolute, continuous nor prismatic, the model has more
            than ``TREE_MAX_JOINTS`` joints, or ``payload`` / ``mass_scale`` are invalid.
        """
        return cls(path=os.fspath(path), ee_frame=ee_frame,
                   locked_joints=locked_joints,  # type: ignore[arg-type]  # (__post_init__
                   locked_positions=locked_positions,  # type: ignore[arg-type]  # converts)
                   payload=payload, mass_scale=mass_scale)

    @classmethod
    def file_keys(cls) -> tuple[str, ...]:
        """The keys of a URDF robot's table: a file by ``path`` or by its place in the
        example-robot-data package (``example_robot_data``), and the constructor's
        arguments."""
        return (*super().file_keys(), "example_robot_data")

    @classmethod
    def from_dict(cls, d: Mapping | Table, path: str = "robot") -> UrdfRobot:
        """The robot of a scenario table at ``path`` (``robot`` or ``plant.robot``), the
        inverse of :meth:`to_dict`; errors name ``path.<key>``.

        Exactly one of ``path`` (a URDF file) and ``example_robot_data`` (a file of that
        package) names the file; Pinocchio's own messages on stderr are held back when the
        file is refused (the error names it).
        """
        t = Table(d, path).only(cls.file_keys())
        if ("path" in t) == ("example_robot_data" in t):
            t.fail(f"{path} needs exactly one of '{path}.path' (a URDF file) and "
                   f"'{path}.example_robot_data' (a file of that package)")
        _pinocchio(f"{path}.type = 'urdf'")  # without Pinocchio: MissingExtra naming the extra
        if "path" in t:
            file = t.string("path")
        else:
            rel = t.string("example_robot_data")
            try:
                file = str(example_robot_data_path(rel))
            except FileNotFoundError as err:
                t.fail(f"{path}.example_robot_data: {err}", "example_robot_data")
        kw: dict = {}
        if t.get("ee_frame") is not None:
            kw["ee_frame"] = t.string("ee_frame")
        if "locked_joints" in t:
            joints = t["locked_joints"]
            if not isinstance(joints, list | tuple):
                t.fail(f"{path}.locked_joints must be a list of joint names, got {joints!r}",
                       "locked_joints")
            kw["locked_joints"] = [string(j, f"{path}.locked_joints[{i}]")
                                   for i, j in enumerate(joints)]
        lp = t.get("locked_positions")
        if isinstance(lp, Mapping):
            kw["locked_positions"] = {str(k): number(v, f"{path}.locked_positions.{k}")
                                      for k, v in lp.items()}
        elif lp is not None:
            kw["locked_positions"] = t.vector("locked_positions")
        for key in ("payload", "mass_scale"):
            if key in t:
                kw[key] = t.number(key)
        if not Path(file).is_file():
            t.fail(f"{path}.path: no such URDF file: {file}", "path")
        with building(path, "UrdfRobot"), _quiet_fd2():
            return cls.from_urdf(file, **kw)

    def __post_init__(self) -> None:
        pin = _pinocchio()
        object.__setattr__(self, "path", os.fspath(self.path))
        if isinstance(self.locked_joints, str):
            raise ScenarioError("UrdfRobot.locked_joints must be a sequence of joint names, "
                                f"got the string {self.locked_joints!r}",
                                key="UrdfRobot.locked_joints")
        locked = tuple(str(nm) for nm in self.locked_joints)
        object.__setattr__(self, "locked_joints", locked)
        if len(set(locked)) != len(locked):
            raise ScenarioError(f"UrdfRobot.locked_joints has duplicates: {list(locked)}",
                                key="UrdfRobot.locked_joints")
        positions = self._locked_values(locked, self.locked_positions)
        object.__setattr__(self, "locked_positions", positions)
        payload = float(self.payload)
        if not (math.isfinite(payload) and payload >= 0.0):
            raise ScenarioError(f"UrdfRobot.payload must be finite and >= 0, got "
                                f"{self.payload}", key="UrdfRobot.payload")
        scale = float(self.mass_scale)
        if not (math.isfinite(scale) and scale > 0.0):
            raise ScenarioError(f"UrdfRobot.mass_scale must be finite and > 0, "
                                f"got {self.mass_scale}", key="UrdfRobot.mass_scale")
        object.__setattr__(self, "payload", payload)
        object.__setattr__(self, "mass_scale", scale)

        path = Path(self.path)
        if not path.is_file():
            raise FileNotFoundError(f"URDF file not found: {self.path}")
        try:
            model = pin.buildModelFromUrdf(str(path))
        except Exception as exc:  # Pinocchio raises ValueError/RuntimeError for bad files
            raise ValueError(f"could not parse URDF {self.path}: {exc}") from exc

        # lock joints (a gripper's fingers), at the given positions
        if locked:
            q_ref = pin.neutral(model)
            ids = []
            for nm, val in zip(locked, positions or (None,) * len(locked), strict=True):
                if not model.existJointName(nm):
                    names = list(model.names)[1:]
                    raise ValueError(f"unknown locked joint {nm!r} in {self.path}; "
                                     f"joints: {names}")
                jid = model.getJointId(nm)
                jm = model.joints[jid]
                if val is not None:
                    iq = jm.idx_q
                    if jm.nq == 1:
                        q_ref[iq] = val
                    elif jm.nq == 2 and jm.nv == 1:  # continuous joint: (cos, sin)
                        q_ref[iq] = math.cos(val)
                        q_ref[iq + 1] = math.sin(val)
                    else:
                        raise ValueError(f"cannot lock joint {nm!r} ({jm.shortname()}) at a "
                                         "scalar position; omit locked_positions to lock it "
                                         "at its neutral configuration")
                ids.append(jid)
            model = pin.buildReducedModel(model, ids, q_ref)

        n = model.njoints - 1
        if n < 1:
            raise ValueError(f"URDF {self.path} has no movable joint left")
        if n > TREE_MAX_JOINTS:
            raise ValueError(f"URDF {self.path} has {n} joints, more than TREE_MAX_JOINTS = "
                             f"{TREE_MAX_JOINTS}")
        types = []
        for j in range(1, model.njoints):
            short = model.joints[j].shortname()
            if short in _REVOLUTE:
                types.append(JOINT_REVOLUTE)
            elif short in _PRISMATIC:
                types.append(JOINT_PRISMATIC)
            else:
                raise ValueError(
                    f"joint {model.names[j]!r} of {self.path} has the unsupported type "
                    f"{short}; only revolute, continuous and prismatic joints are supported "
                    "(lock it with locked_joints, or remove it)")

        # end-effector frame
        if self.ee_frame is None:
            fid = model.nframes - 1
        else:
            if not model.existFrame(str(self.ee_frame)):
                names = [f.name for f in model.frames]
                raise ValueError(f"unknown end-effector frame {self.ee_frame!r} in "
                                 f"{self.path}; frames: {names}")
            fid = model.getFrameId(str(self.ee_frame))
        frame = model.frames[fid]
        ee_joint = int(frame.parentJoint)

        # modelling knobs: scale the links, then add the payload at the end effector
        for j in range(1, model.njoints):
            inert = model.inertias[j]
            model.inertias[j] = pin.Inertia(inert.mass * scale, inert.lever.copy(),
                                            inert.inertia * scale)
        if payload > 0.0 and ee_joint > 0:
            model.inertias[ee_joint] = model.inertias[ee_joint] + pin.Inertia(
                payload, frame.placement.translation.copy(), np.zeros((3, 3)))

        ip, fp = self._pack(pin, model, types, ee_joint, frame.placement.translation)
        fp.setflags(write=False)
        ip.setflags(write=False)
        object.__setattr__(self, "_ip", ip)
        object.__setattr__(self, "_fp", fp)
        object.__setattr__(self, "_pin", (model, fid))
        object.__setattr__(self, "_info", {
            "ee_frame": frame.name,
            "joint_names": tuple(model.names[j] for j in range(1, model.njoints)),
        })

    @staticmethod
    def _locked_values(locked: tuple[str, ...], values) -> tuple[float, ...] | None:
        if values is None:
            return None
        if isinstance(values, Mapping):
            unknown = set(values) - set(locked)
            if unknown:
                raise ScenarioError(f"UrdfRobot.locked_positions names joints that are not "
                                    f"locked: {sorted(unknown)}",
                                    key="UrdfRobot.locked_positions")
            vals = tuple(float(values.get(nm, 0.0)) for nm in locked)
        else:
            vals = tuple(float(v) for v in np.asarray(values, dtype=float).ravel())
            if len(vals) != len(locked):
                raise ScenarioError(f"UrdfRobot.locked_positions has {len(vals)} entries for "
                                    f"{len(locked)} locked joints",
                                    key="UrdfRobot.locked_positions")
        if not all(math.isfinite(v) for v in vals):
            raise ScenarioError(f"UrdfRobot.locked_positions must be finite, got {vals}",
                                key="UrdfRobot.locked_positions")
        return vals

    @staticmethod
    def _pack(pin, model, types, ee_joint: int, ee_pos) -> tuple[np.ndarray, np.ndarray]:
        """The ``(iparams, fparams)`` of :mod:`ftoc.robots.tree` from a Pinocchio model.

        Each joint frame is re-oriented by a rotation ``P`` with ``P e_z = axis`` so that the
        kernels only ever rotate about / translate along the local z axis.
        """
        n = model.njoints - 1
        ip = np.empty(IP_HEAD + 2 * n, dtype=np.int64)
        fp = np.zeros(FP_HEAD + FP_STRIDE * n)
        ip[IP_N] = n
        ip[IP_EE] = ee_joint - 1
        q0 = pin.neutral(model)
        frames = [np.eye(3)]  # P of every joint, universe first
        for j in range(1, model.njoints):
            jm = model.joints[j]
            jd = jm.createData()
            jm.calc(jd, q0)
            S = np.asarray(jd.S, dtype=float).reshape(6)
            axis = S[3:] if types[j - 1] == JOINT_REVOLUTE else S[:3]
            P = _axis_frame(axis)
            frames.append(P)
            par = int(model.parents[j])
            Pp = frames[par]
            place = model.jointPlacements[j]
            R0 = Pp.T @ place.rotation @ P
            p0 = Pp.T @ place.translation
            inert = model.inertias[j]
            com = P.T @ inert.lever
            Ic = P.T @ inert.inertia @ P
            b = FP_HEAD + FP_STRIDE * (j - 1)
            fp[b + FP_R0:b + FP_R0 + 9] = R0.ravel()
            fp[b + FP_P0:b + FP_P0 + 3] = p0
            fp[b + FP_MASS] = inert.mass
            fp[b + FP_COM:b + FP_COM + 3] = com
            fp[b + FP_INERTIA:b + FP_INERTIA + 6] = [Ic[0, 0], Ic[1, 1], Ic[2, 2], Ic[0, 1],
                                                      Ic[0, 2], Ic[1, 2]]
            ip[IP_HEAD + j - 1] = par - 1
            ip[IP_HEAD + n + j - 1] = types[j - 1]
        fp[FP_GRAVITY:FP_GRAVITY + 3] = model.gravity.linear
        fp[FP_EE:FP_EE + 3] = frames[ee_joint].T @ np.asarray(ee_pos, dtype=float)
        return ip, fp

    def __reduce__(self):
        # Pickle the arguments, not the Pinocchio model: unpickling re-parses the URDF.
        return (_rebuild, (self.path, self.ee_frame, self.locked_joints, self.locked_positions,
                           self.payload, self.mass_scale))

    # -- RobotModel --------------------------------------------------------------------
    @property
    def n(self) -> int:
        return int(self._ip[IP_N])

    @property
    def kind(self) -> int:
        return KIND_TREE

    @property
    def iparams(self) -> np.ndarray:
        # A fresh writable copy: the same array type as every other model's iparams, so one
        # compiled loop serves all robots; the model's own copy stays read-only.
        return self._ip.copy()

    @property
    def fparams(self) -> np.ndarray:
        return self._fp

    def to_dict(self) -> dict:
        """Description from which :meth:`from_dict` rebuilds the model.

        A file of the example-robot-data package is named by its path inside the package
        (``example_robot_data``), so that the description moves between machines.
        """
        rel = example_robot_data_relative(self.path)
        where = {"example_robot_data": rel} if rel is not None else {"path": self.path}
        return {
            "type": "urdf",
            **where,
            "ee_frame": self._info["ee_frame"],
            "locked_joints": list(self.locked_joints),
            "locked_positions": (None if self.locked_positions is None
                                 else list(self.locked_positions)),
            "payload": self.payload,
            "mass_scale": self.mass_scale,
        }

    # -- extras ------------------------------------------------------------------------
    @property
    def ee_frame_name(self) -> str:
        """Name of the end-effector frame actually used (resolves ``ee_frame=None``)."""
        return self._info["ee_frame"]

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the joints, in the order of q."""
        return self._info["joint_names"]

    def pinocchio_model(self):
        """A copy of the Pinocchio model (reduced, scaled, with payload) and the EE frame id.

        The oracle against which the compiled kernels are tested.
        """
        pin = _pinocchio()
        model, fid = self._pin
        return pin.Model(model), fid

    def pinocchio_configuration(self, q) -> np.ndarray:
        """Pinocchio's configuration vector for joint positions ``q`` (continuous joints
        become ``(cos, sin)``); velocities need no conversion."""
        q = self._q(q)
        model, _ = self._pin
        out = np.empty(model.nq)
        for j in range(1, model.njoints):
            jm = model.joints[j]
            if jm.nq == 2:
                out[jm.idx_q] = math.cos(q[j - 1])
                out[jm.idx_q + 1] = math.sin(q[j - 1])
            else:
                out[jm.idx_q] = q[j - 1]
        return out


@contextmanager
def _quiet_fd2() -> Iterator[None]:
    """Hold back what C/C++ code writes to file descriptor 2 (Pinocchio's URDF parser).

    On success the text is passed on to stderr; on an error it is dropped, so the error is
    the one line the caller raises (which names the file).
    """
    import sys
    import tempfile

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable fd 2: nothing to hold back
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        ok = False
        try:
            yield
            ok = True
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if ok:
                tmp.seek(0)
                text = tmp.read()
                if text:
                    os.write(2, text)


def _rebuild(path, ee_frame, locked_joints, locked_positions, payload, mass_scale) -> UrdfRobot:
    return UrdfRobot(path=path, ee_frame=ee_frame, locked_joints=locked_joints,
                     locked_positions=locked_positions, payload=payload, mass_scale=mass_scale)
