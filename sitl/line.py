"""The power line in the simulator: wheel contact on a conductor, walking, collisions (pure).

The FPLIR hangs on a conductor by its walking wheels. This module gives the forces the line
puts on the airframe and says when the robot touches the line or a tower anywhere else; the
rigid-body integration stays in ``sitl.dynamics`` (``step``'s ``external`` argument) and
``sitl.sim`` calls ``LineModel.contact`` once per physics step.

Geometry of the robot (body frame FRD, about the centre of mass):

- **Wheels**: one contact point at ``wheel_offset_frd_m`` (default 0.35 m above the CG on the
  body z axis), the bottom of the wheels' V-groove. The wheels ride on the wire; the body hangs
  below it, so the robot is a pendulum under the line.
- **Body**: the box of Table 1 (1.76 × 1.76 × 1.1 m) centred on the CG, with a slot along its
  x axis, ``slot_half_width_m`` wide on each side, open from the bottom up through the top: the
  wire enters it from below during a vertical descent and ends in the groove. A conductor
  anywhere in the box outside the slot is a collision, and so is a tower overlapping the box.
- **Groove**: the wire is caught when it meets the wheels within ``groove_half_width_m``
  laterally; meeting them farther out (still in the slot) hits the wheel's flange: a
  collision. So a touchdown must be within 6 cm laterally and, for the body's 0.88 m half
  length to keep the wire inside the 12 cm slot, within a few degrees of the conductor's
  heading: the goals of the landing (5 cm, 3°) are what this geometry leaves room for.

Contact forces, in the plane normal to the conductor at the nearest point of the wire to the
wheels (``n_up``: the world's up made normal to the tangent; ``n_lat``: horizontal, normal to
both):

- support: a stiff spring-damper on the penetration along ``n_up`` (2e5 N/m, 6e3 N·s/m: the
  38 kg robot sinks 1.9 mm at rest and under 3 mm after a 0.2 m/s touchdown), never pulling;
  penetrating deeper than ``max_penetration_m`` is a collision (the groove bottomed out);
- groove: a lateral spring-damper centring the wire in the groove, its force at most the
  support force times the slope of the groove's flanks (``wheel_depth_m`` over
  ``groove_half_width_m``, 10 cm over 6 cm: 1.67). A V-groove holds the wire sideways only
  with its flanks, which push as hard as the wheels are pressed onto the wire; past that the
  wire slides up the flank;
- wheels: along the tangent a drive holding the wheel speed at the commanded walking speed
  (0 when not walking: the geared drive brakes), limited to ``max_drive_force_n`` and to the
  wheels' friction on the wire, ``traction_coefficient`` times the support force; the tangent
  is 3-D, so walking follows the slope of the sagging span;
- torques: every force acts at the wheels (r × F about the CG); while in contact the two
  wheels and their arms also damp roll and pitch and align the body's x axis with the
  conductor (the groove's grip), in proportion to the share of the weight the wheels carry.

So the line lets go of the robot gradually: as the thrust takes the weight at a lift-off, the
support force falls to zero and with it every lateral, along-line and angular hold of the
wheels, and the wind acts on the robot in full before the wheels leave the wire. (A wire that
held the robot sideways at full stiffness until the last millimetre and then let go at once
would hide a lift-off's drift until the wheels were clear of it.)

``supported`` (the robot rests on the line) is contact with the thrust unable to carry the
weight, the same rule as the ground in ``sitl.dynamics``: the autopilot's land detector reads it
as on the ground, so EXTENDED_SYS_STATE says ON_GROUND while the robot hangs on the line.

Conductors are followed as polylines sampled every ``sample_m`` along their exact curve
(``guidance.conductors.point_along``): a 60 m span sagging 1.5 m (a = 300 m) is within 30 µm of
its chords at 0.25 m. Segments are hashed into 1 m cells so a step looks only at the few near
the robot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from fplir_companion.guidance.conductors import Conductor, Tower, point_along
from sitl.dynamics import GRAVITY_M_S2, ZERO3, Quat, RigidBodyState, Vec3

#: Size of the cells the conductor segments are hashed into (m).
_CELL_M = 1.0


@dataclass(frozen=True)
class LineParams:
    """The robot's wheels, slot and body as the line sees them (see the module docstring).

    Parameters
    ----------
    wheel_offset_frd_m : contact point (groove bottom) from the CG, body FRD (m).
    body_half_frd_m : half extents of the body box about the CG (m).
    slot_half_width_m : half width of the slot along the body x axis (m).
    groove_half_width_m : lateral capture of the wheels' groove (m).
    wheel_depth_m : how far below the groove bottom (body down) the wheel's rim reaches (m).
    max_penetration_m : deeper support-spring penetration is a collision (m).
    stiffness_n_m, damping_n_s_m : support spring-damper along the normal.
    lateral_stiffness_n_m, lateral_damping_n_s_m : groove centring.
    drive_gain_n_s_m, max_drive_force_n : wheel speed servo along the conductor.
    traction_coefficient : friction of the wheels on the wire: the drive's force is at most
        this times the support force.
    max_walk_speed_m_s : wheel speed at a wheel command of 1 (``sitl.wheels``).
    tilt_damping_nm_s_rad : roll and pitch damping while on the line.
    yaw_stiffness_nm_rad, yaw_damping_nm_s_rad : alignment of the body with the conductor.
    sample_m : spacing of the polyline that follows each conductor (m).
    """

    wheel_offset_frd_m: Vec3 = (0.0, 0.0, -0.35)
    body_half_frd_m: Vec3 = (0.88, 0.88, 0.55)
    slot_half_width_m: float = 0.12
    groove_half_width_m: float = 0.06
    wheel_depth_m: float = 0.10
    max_penetration_m: float = 0.05
    stiffness_n_m: float = 2.0e5
    damping_n_s_m: float = 6.0e3
    lateral_stiffness_n_m: float = 2.0e4
    lateral_damping_n_s_m: float = 2.0e3
    drive_gain_n_s_m: float = 1.5e4
    max_drive_force_n: float = 300.0
    traction_coefficient: float = 0.8
    max_walk_speed_m_s: float = 0.5
    tilt_damping_nm_s_rad: float = 150.0
    yaw_stiffness_nm_rad: float = 500.0
    yaw_damping_nm_s_rad: float = 150.0
    sample_m: float = 0.25


@dataclass(frozen=True)
class Contact:
    """What the line does to the robot in one step.

    Attributes
    ----------
    force_ned_n : total contact force at the CG, NED (N).
    torque_frd_nm : its torque about the CG plus the contact damping, body FRD (N·m).
    on_line : the wheels touch a conductor (``conductor`` names it).
    supported : on the line with the thrust unable to carry the weight (rests on it).
    conductor : the conductor the wheels are on, or "".
    at_m : arc length of the wheels along it (m), NaN off the line.
    penetration_m : support-spring penetration (m), 0 off the line.
    collision : what was hit, e.g. ``collision with A1 at N10.00 E1.20 D-10.90`` (fits a
        STATUSTEXT's 50 characters), or "".
    collision_detail : how, e.g. ``wheel flange, 8 cm off the groove``, or "".
    """

    force_ned_n: Vec3 = ZERO3
    torque_frd_nm: Vec3 = ZERO3
    on_line: bool = False
    supported: bool = False
    conductor: str = ""
    at_m: float = math.nan
    penetration_m: float = 0.0
    collision: str = ""
    collision_detail: str = ""


NO_CONTACT = Contact()


@dataclass(frozen=True)
class _Wire:
    name: str
    points: tuple[Vec3, ...]
    at_m: tuple[float, ...]  # arc length of each point


@dataclass(frozen=True)
class _Box:
    name: str
    lo: Vec3
    hi: Vec3


def _rot(q: Quat) -> tuple[Vec3, Vec3, Vec3]:
    """Rows of the rotation matrix body FRD -> NED."""
    w, x, y, z = q
    return (
        (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
        (2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)),
        (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)),
    )


def _mul(m: tuple[Vec3, Vec3, Vec3], v: Vec3) -> Vec3:
    return (
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    )


def _mul_t(m: tuple[Vec3, Vec3, Vec3], v: Vec3) -> Vec3:
    return (
        m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
        m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
        m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
    )


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _segment_hits_box(p: Vec3, q: Vec3, lo: Vec3, hi: Vec3) -> float | None:
    """Parameter in [0, 1] where segment p→q enters the box [lo, hi], or None (slab test)."""
    t0, t1 = 0.0, 1.0
    for k in range(3):
        d = q[k] - p[k]
        if abs(d) < 1e-15:
            if p[k] < lo[k] or p[k] > hi[k]:
                return None
            continue
        ta, tb = (lo[k] - p[k]) / d, (hi[k] - p[k]) / d
        if ta > tb:
            ta, tb = tb, ta
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 > t1:
            return None
    return t0


def _obb_overlaps_aabb(
    c: Vec3, axes: tuple[Vec3, Vec3, Vec3], half: Vec3, lo: Vec3, hi: Vec3
) -> bool:
    """Separating-axis test of an oriented box (centre, unit axes, half extents) and an AABB."""
    bc = tuple(0.5 * (lo[k] + hi[k]) for k in range(3))
    bh = tuple(0.5 * (hi[k] - lo[k]) for k in range(3))
    t = (bc[0] - c[0], bc[1] - c[1], bc[2] - c[2])
    world: tuple[Vec3, Vec3, Vec3] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    cands: list[Vec3] = [*world, *axes]
    cands += [_cross(a, b) for a in world for b in axes]
    for ax in cands:
        if _dot(ax, ax) < 1e-12:
            continue
        ra = sum(bh[k] * abs(ax[k]) for k in range(3))
        rb = sum(half[j] * abs(_dot(ax, axes[j])) for j in range(3))
        if abs(_dot(t, ax)) > ra + rb:
            return False
    return True


def _at(p: Vec3) -> str:
    return f"N{p[0]:.2f} E{p[1]:.2f} D{p[2]:.2f}"


@dataclass
class LineModel:
    """The conductors and towers of one conductor file, as the simulated robot meets them.

    Pure: ``contact`` is a function of the state, the thrust and the walking command; the
    only thing kept between calls is the segment hash built at construction.

    Parameters
    ----------
    conductors, towers : from ``files.conductorfile.load_conductors``.
    params : the robot's wheels and body.
    mass_kg : the robot's mass (the weight the thrust must carry to lift off).
    """

    conductors: Sequence[Conductor]
    towers: Sequence[Tower] = ()
    params: LineParams = field(default_factory=LineParams)
    mass_kg: float = 38.0
    _wires: list[_Wire] = field(default_factory=list, init=False, repr=False)
    _boxes: list[_Box] = field(default_factory=list, init=False, repr=False)
    _cells: dict[tuple[int, int, int], list[tuple[int, int]]] = field(
        default_factory=dict, init=False, repr=False
    )

    def __post_init__(self) -> None:
        ds = self.params.sample_m
        for c in self.conductors:
            n = max(1, math.ceil(c.length_m / ds))
            ats = tuple(c.length_m * i / n for i in range(n + 1))
            pts = tuple(point_along(c, a)[0] for a in ats)
            self._wires.append(_Wire(c.name, pts, ats))
        for t in self.towers:
            lo, hi = t.box_ned_m
            self._boxes.append(_Box(t.name, lo, hi))
        hb = self.params.body_half_frd_m
        margin = math.sqrt(_dot(hb, hb)) + 0.2
        for wi, w in enumerate(self._wires):
            for si in range(len(w.points) - 1):
                a, b = w.points[si], w.points[si + 1]
                c_lo = [math.floor((min(a[k], b[k]) - margin) / _CELL_M) for k in range(3)]
                c_hi = [math.floor((max(a[k], b[k]) + margin) / _CELL_M) for k in range(3)]
                for i in range(c_lo[0], c_hi[0] + 1):
                    for j in range(c_lo[1], c_hi[1] + 1):
                        for k in range(c_lo[2], c_hi[2] + 1):
                            self._cells.setdefault((i, j, k), []).append((wi, si))

    @classmethod
    def of(cls, obstacles: Sequence[object]) -> LineModel:
        """The line of a conductor file's obstacles (``files.conductorfile.load_conductors``):
        its conductors and towers, anything else left out."""
        return cls(
            [o for o in obstacles if isinstance(o, Conductor)],
            [o for o in obstacles if isinstance(o, Tower)],
        )

    @property
    def max_walk_speed_m_s(self) -> float:
        """Wheel speed at a walking command of 1 (m/s)."""
        return self.params.max_walk_speed_m_s

    def _near(self, p: Vec3) -> list[tuple[int, int]]:
        key = (
            math.floor(p[0] / _CELL_M),
            math.floor(p[1] / _CELL_M),
            math.floor(p[2] / _CELL_M),
        )
        return self._cells.get(key, [])

    def contact(self, state: RigidBodyState, thrust_n: float, walk_cmd: float) -> Contact:
        """The line's forces on the robot and any collision, for one physics step.

        Parameters
        ----------
        state : the airframe at the start of the step.
        thrust_n : the rotors' total thrust (N) now.
        walk_cmd : walking command in [-1, 1] of ``max_walk_speed_m_s``, positive toward
            increasing arc length of the conductor; 0 brakes the wheels.
        """
        prm = self.params
        cg = state.pos_ned_m
        rot = _rot(state.quat_wxyz)
        axes = (
            (rot[0][0], rot[1][0], rot[2][0]),
            (rot[0][1], rot[1][1], rot[2][1]),
            (rot[0][2], rot[1][2], rot[2][2]),
        )
        half = prm.body_half_frd_m
        for box in self._boxes:
            if _obb_overlaps_aabb(cg, axes, half, box.lo, box.hi):
                return Contact(
                    collision=f"collision with {box.name} at {_at(cg)}",
                    collision_detail="body box overlaps the tower",
                )
        near = self._near(cg)
        if not near:
            return NO_CONTACT

        r_world = _mul(rot, prm.wheel_offset_frd_m)
        wheel = (cg[0] + r_world[0], cg[1] + r_world[1], cg[2] + r_world[2])
        w_slot = prm.slot_half_width_m
        walls = (
            ((-half[0], -half[1], -half[2]), (half[0], -w_slot, half[2])),
            ((-half[0], w_slot, -half[2]), (half[0], half[1], half[2])),
        )
        best: tuple[float, int, int, float] | None = None
        for wi, si in near:
            wire = self._wires[wi]
            a, b = wire.points[si], wire.points[si + 1]
            ab = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
            # The body's walls: the segment in body coordinates against the two boxes.
            pa = _mul_t(rot, (a[0] - cg[0], a[1] - cg[1], a[2] - cg[2]))
            pb = _mul_t(rot, (b[0] - cg[0], b[1] - cg[1], b[2] - cg[2]))
            for lo, hi in walls:
                s = _segment_hits_box(pa, pb, lo, hi)
                if s is not None:
                    hit = (a[0] + s * ab[0], a[1] + s * ab[1], a[2] + s * ab[2])
                    return Contact(
                        collision=f"collision with {wire.name} at {_at(hit)}",
                        collision_detail="conductor inside the body outside the slot",
                    )
            ll = _dot(ab, ab)
            u = _dot((wheel[0] - a[0], wheel[1] - a[1], wheel[2] - a[2]), ab) / ll
            u = 0.0 if u < 0.0 else 1.0 if u > 1.0 else u
            c = (a[0] + u * ab[0], a[1] + u * ab[1], a[2] + u * ab[2])
            d2 = (wheel[0] - c[0]) ** 2 + (wheel[1] - c[1]) ** 2 + (wheel[2] - c[2]) ** 2
            if best is None or d2 < best[0]:
                best = (d2, wi, si, u)
        if best is None:
            return NO_CONTACT
        _, wi, si, u = best
        wire = self._wires[wi]
        a, b = wire.points[si], wire.points[si + 1]
        ab = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
        seg_len = math.sqrt(_dot(ab, ab))
        t = (ab[0] / seg_len, ab[1] / seg_len, ab[2] / seg_len)
        c = (a[0] + u * ab[0], a[1] + u * ab[1], a[2] + u * ab[2])
        # n_up: world up made normal to the tangent; n_lat completes the frame.
        up = (t[2] * t[0], t[2] * t[1], t[2] * t[2] - 1.0)
        nu = math.sqrt(_dot(up, up))
        n_up = (up[0] / nu, up[1] / nu, up[2] / nu)
        n_lat = _cross(t, n_up)
        d = (wheel[0] - c[0], wheel[1] - c[1], wheel[2] - c[2])
        pen = -_dot(d, n_up)
        lat = _dot(d, n_lat)
        if pen <= 0.0 or pen > prm.wheel_depth_m or abs(lat) > w_slot:
            return NO_CONTACT
        at_m = wire.at_m[si] + u * (wire.at_m[si + 1] - wire.at_m[si])
        if abs(lat) > prm.groove_half_width_m:
            return Contact(
                collision=f"collision with {wire.name} at {_at(c)}",
                collision_detail=f"wheel flange, {abs(lat) * 100.0:.0f} cm off the groove",
            )
        if pen > prm.max_penetration_m:
            return Contact(
                collision=f"collision with {wire.name} at {_at(c)}",
                collision_detail=f"wheels bottomed out, {pen * 1000.0:.0f} mm deep",
            )

        # Velocity of the wheels: v + ω × r, ω in NED.
        omega = _mul(rot, state.rate_frd_rad_s)
        wr = _cross(omega, r_world)
        v = state.vel_ned_m_s
        vw = (v[0] + wr[0], v[1] + wr[1], v[2] + wr[2])
        f_up = prm.stiffness_n_m * pen - prm.damping_n_s_m * _dot(vw, n_up)
        f_up = max(f_up, 0.0)
        f_lat = -prm.lateral_stiffness_n_m * lat - prm.lateral_damping_n_s_m * _dot(vw, n_lat)
        lat_max = f_up * prm.wheel_depth_m / prm.groove_half_width_m  # the flanks' hold
        f_lat = lat_max if f_lat > lat_max else -lat_max if f_lat < -lat_max else f_lat
        cmd = 1.0 if walk_cmd > 1.0 else -1.0 if walk_cmd < -1.0 else walk_cmd
        v_cmd = cmd * prm.max_walk_speed_m_s
        f_t = prm.drive_gain_n_s_m * (v_cmd - _dot(vw, t))
        f_max = min(prm.max_drive_force_n, prm.traction_coefficient * f_up)
        f_t = f_max if f_t > f_max else -f_max if f_t < -f_max else f_t
        force = (
            f_up * n_up[0] + f_lat * n_lat[0] + f_t * t[0],
            f_up * n_up[1] + f_lat * n_lat[1] + f_t * t[1],
            f_up * n_up[2] + f_lat * n_lat[2] + f_t * t[2],
        )
        tq = _mul_t(rot, _cross(r_world, force))
        p, q, r = state.rate_frd_rad_s
        t_body = _mul_t(rot, t)
        yaw_err = math.atan2(t_body[1], t_body[0])
        if yaw_err > 0.5 * math.pi:
            yaw_err -= math.pi
        elif yaw_err < -0.5 * math.pi:
            yaw_err += math.pi
        # The grip of the wheels and their arms: as strong as the share of the weight they carry.
        grip = min(f_up / (self.mass_kg * GRAVITY_M_S2), 1.0)
        kd = prm.tilt_damping_nm_s_rad * grip
        torque = (
            tq[0] - kd * p,
            tq[1] - kd * q,
            tq[2] + grip * (prm.yaw_stiffness_nm_rad * yaw_err - prm.yaw_damping_nm_s_rad * r),
        )
        zz = 1.0 - 2.0 * (state.quat_wxyz[1] ** 2 + state.quat_wxyz[2] ** 2)
        supported = thrust_n * zz <= self.mass_kg * GRAVITY_M_S2
        return Contact(
            force_ned_n=force,
            torque_frd_nm=torque,
            on_line=True,
            supported=supported,
            conductor=wire.name,
            at_m=at_m,
            penetration_m=pen,
        )


def hanging_state(model: LineModel, conductor: str, at_m: float) -> RigidBodyState:
    """The robot at rest on ``conductor`` at arc length ``at_m``, facing along it.

    Its CG is below the wire point by the wheel offset, level, at rest; tests and a SITL started
    on the line begin here.
    """
    c = next((c for c in model.conductors if c.name == conductor), None)
    if c is None:
        raise ValueError(f"no conductor {conductor!r}")
    p, t = point_along(c, at_m)
    yaw = math.atan2(t[1], t[0])
    off = model.params.wheel_offset_frd_m
    static_pen_m = model.mass_kg * GRAVITY_M_S2 / model.params.stiffness_n_m
    return RigidBodyState(
        pos_ned_m=(p[0], p[1], p[2] - off[2] + static_pen_m),
        quat_wxyz=(math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)),
        on_ground=False,
    )
