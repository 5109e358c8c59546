"""Plant faults: a wrapper around either plant that switches faults on at their onset.

:class:`FaultyPlant` is built by :func:`qsim.sim.simulate` only when the scenario configures a plant fault, so a
run without faults steps the bare plant (no per-step cost). It splits a step at an onset (a whole number of
physics steps), writes the event, and then:

* motor faults act on the voltage the driver delivers to motor i (after the driver's [u_min, u_max] clip):
  ``loss``: u_i → f·u_i, which is k_u → f·k_u in (14) and in the MuJoCo motor torque
  τ_i = I_r(k_u u_i − …) + dΩ_i² (k_u only ever multiplies u_i); ``out``: u_i = 0 (the driver delivers nothing;
  the rotor spins down under (14)'s own losses); ``stuck``: u_i held at ``voltage_V`` (or at the voltage
  commanded at the onset);
* the battery (``qsim.faults.battery``) caps every motor voltage at the pack's terminal voltage; when it has given
  all the charge it held it is empty (0 V): the run ends at the next control sample, as the crash "battery empty
  at t = … s" (through :meth:`FaultyPlant.ground_contact_speed`, the loop's termination check);
* a payload changes the frame body's mass, CoM (``body_ipos``) and inertia (``body_inertia``/``body_iquat``,
  about the new CoM) in MuJoCo, then ``mj_setConst`` re-derives what depends on them (the dynamic state is kept
  exactly); on the analytic plant only the mass changes (an offset needs MuJoCo);
* a rotor imbalance moves rotor i's CoM off its spin axis by e (``body_ipos`` of the rotor body, rotating with
  it), so MuJoCo itself produces the m_r·e·Ω² force at the rotor frequency on the frame (MuJoCo plant only).

The controller keeps its nominal model throughout: these are model-mismatch studies.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from qsim.faults.battery import Pack

__all__ = ["FaultyPlant", "payload_inertial"]


def payload_inertial(m_f: float, I_f, dm: float, r) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, CoM and inertia (3×3, about the new CoM, body axes) of a body of mass ``m_f`` with CoM at its
    origin and diagonal inertia ``I_f`` after adding a point mass ``dm`` (negative: removing one) at ``r``."""
    r = np.asarray(r, dtype=float)
    m = m_f + dm
    c = dm * r / m
    E = np.eye(3)
    I = np.diag(np.asarray(I_f, dtype=float)) + m_f * (c @ c * E - np.outer(c, c))
    d = r - c
    I = I + dm * (d @ d * E - np.outer(d, d))
    return m, c, I


class FaultyPlant:
    """``plant`` with the plant faults of ``faults`` (a :class:`~qsim.faults.config.FaultConfig`)."""

    def __init__(self, plant, faults, events: list, physics_dt: float) -> None:
        self._p = plant
        self.faults = faults
        self.events = events
        self.h = physics_dt
        self.params = plant.params
        self._mujoco = hasattr(plant, "model") and hasattr(plant, "data")
        if not self._mujoco and faults.imbalance is not None:
            raise ValueError("faults.imbalance: expected the MuJoCo plant (plant = \"mujoco\"), got the analytic plant")
        if not self._mujoco and faults.payload is not None and any(faults.payload.offset_m):
            raise ValueError("faults.payload.offset_m: a CoM offset needs the MuJoCo plant; the analytic plant "
                             f"takes a mass change only, got offset {faults.payload.offset_m}")
        r = plant.params.rotor
        self._lo, self._hi = r.u_min, r.u_max
        self.pack = Pack(faults.battery, r) if faults.battery is not None else None
        self.pack_log: list = []  # (t, V, I, SoC) per step while a battery is configured
        self.hover_lost_s = None  # first time the pack voltage fell below the hover voltage
        self.empty_s = None  # when the pack ran empty (the run ends then)
        self._end = None  # the qsim.checks.PlantEnd reason once it has
        self._contact = getattr(plant, "ground_contact_speed", None)
        self.pack_steps = self.pack_limited = 0  # plant steps; those where a command exceeded the pack voltage
        self._u_hover = plant.params.hover_voltage
        self._motor = None  # (index, kind, factor, voltage) once active
        # what a payload or an imbalance changes, to put back by restore(): a plant may be reused by the next
        # run (campaign workers cache plants), which must find the nominal vehicle
        self._params0 = plant.params
        self._inertial0 = None
        if self._mujoco:
            m = plant.model
            self._inertial0 = (m.body_mass.copy(), m.body_ipos.copy(), m.body_inertia.copy(), m.body_iquat.copy())
        self._changed = False
        self.reset()

    # -- delegation ------------------------------------------------------------------------------------
    def __getattr__(self, name):
        return getattr(self._p, name)

    @property
    def state(self):
        return self._p.state

    @property
    def time(self):
        return self._p.time

    def ground_contact_speed(self):
        """The bare plant's contact speed (None without one); once the pack is empty the reason the run ends there
        (a :class:`qsim.checks.PlantEnd`, which the loop's termination check reports as the crash)."""
        if self._end is not None:
            return self._end
        f = self._contact
        return f() if f is not None else None

    def hold(self, u_volts) -> None:
        self._p.hold(self._apply(u_volts, 0.0, commit=False))

    def restore(self) -> None:
        """Put back the nominal mass properties (MuJoCo model, analytic parameters) a payload or an imbalance
        changed; the dynamic state is kept. :func:`qsim.sim.simulate` calls it when the run ends."""
        if not self._changed:
            return
        p = self._p
        if self._mujoco:
            m = p.model
            m.body_mass[:], m.body_ipos[:], m.body_inertia[:], m.body_iquat[:] = self._inertial0
            self._set_const()
        p.params = self._params0
        self._changed = False

    def reset(self, *args, **kw) -> None:
        self.restore()
        self._p.reset(*args, **kw)
        self._n = 0
        self._pending = sorted(((int(round(t / self.h)), name) for t, name in self.faults.onsets()
                                if name in ("motor", "payload", "imbalance", "battery")))
        self._motor = None

    # -- stepping ----------------------------------------------------------------------------------------
    def step(self, u_volts, dt: float) -> None:
        n = int(round(dt / self.h))
        end = self._n + n
        while self._pending and self._pending[0][0] < end:
            k, name = self._pending[0]
            if k > self._n:
                self._step(u_volts, k - self._n)
            self._pending.pop(0)
            self._activate(name, u_volts)
        if end > self._n:
            self._step(u_volts, end - self._n)

    def _step(self, u_volts, n: int) -> None:
        dt = n * self.h
        self._p.step(self._apply(u_volts, dt, commit=True), dt)
        self._n += n

    def _rotor_speeds(self):
        p = self._p
        if self._mujoco:
            return p.data.qvel[6:10].tolist()
        return p.x[12:16].tolist()

    def _apply(self, u_volts, dt: float, commit: bool) -> tuple:
        lo, hi = self._lo, self._hi
        u = [min(hi, max(lo, float(v))) for v in u_volts]
        pack = self.pack
        if pack is not None:
            v0 = pack.voltage
            u = [v if v < v0 else v0 for v in u]
        mf = self._motor
        if mf is not None:
            i, kind, f, vs = mf
            u[i] = f * u[i] if kind == "loss" else (0.0 if kind == "out" else vs)
        if pack is not None and commit:
            V = pack.draw(u, self._rotor_speeds(), dt)
            self.pack_steps += 1
            if max(u_volts) > V:
                self.pack_limited += 1
            u = [v if v < V else V for v in u]
            t = self._n * self.h
            self.pack_log.append((t, V, pack.current, pack.soc))
            if self.hover_lost_s is None and V < self._u_hover:
                self.hover_lost_s = t
                self.events.append((t, f"battery: pack voltage {V:.2f} V below the hover voltage "
                                       f"{self._u_hover:.2f} V (SoC {pack.soc:.3f})"))
            if pack.empty and self.empty_s is None:
                self._empty(t + dt)
        return tuple(u)

    def _empty(self, t: float) -> None:
        from qsim.checks import PlantEnd

        pack = self.pack
        self.empty_s = t
        if self.hover_lost_s is None:  # 0 V from now on
            self.hover_lost_s = t
        mAh = pack.charge_As / 3.6
        held = f"{mAh:.4g} mAh drawn, all a {pack.cfg.capacity_Ah * 1e3:.4g} mAh pack held from SoC {pack.soc0:g}"
        self._end = PlantEnd(f"battery empty at t = {t:.2f} s ({held})")
        self.events.append((t, f"battery: empty ({held}); the cells' cut-off disconnects it (0 V)"))

    def _activate(self, name: str, u_volts) -> None:
        f = self.faults
        t = self._n * self.h
        if name == "motor":
            m = f.motor
            i = m.motor - 1
            if m.kind == "stuck":
                vs = m.voltage_V if m.voltage_V is not None else min(self._hi, max(self._lo, float(u_volts[i])))
                self._motor = (i, "stuck", 1.0, vs)
                text = f"motor {m.motor} stuck at {vs:.3f} V"
            elif m.kind == "out":
                self._motor = (i, "out", 0.0, 0.0)
                text = f"motor {m.motor} out (0 V)"
            else:
                self._motor = (i, "loss", m.factor, 0.0)
                text = f"motor {m.motor} loss of effectiveness: k_u × {m.factor:g}"
        elif name == "payload":
            self._changed = True
            text = self._payload(f.payload)
        elif name == "imbalance":
            self._changed = True
            text = self._imbalance(f.imbalance)
        elif name == "battery":
            b = f.battery
            text = (f"battery: {b.cells}S pack, {b.capacity_Ah:g} Ah from SoC {b.soc0:g}, R_b {b.resistance_ohm:g} Ω, "
                    f"OCV {self.pack.ocv():.2f} V")
        else:  # pragma: no cover
            raise AssertionError(name)
        self.events.append((t, f"fault: {text}"))

    def _set_const(self) -> None:
        """``mj_setConst`` keeping the dynamic state exactly (it evaluates the model at qpos0 in ``data``)."""
        import mujoco

        m, d = self._p.model, self._p.data
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        s = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, s, spec)
        mujoco.mj_setConst(m, d)
        mujoco.mj_setState(m, d, s, spec)
        self._p._fresh = False

    def _payload(self, pl) -> str:
        p = self._p
        if not self._mujoco:  # analytic: the total mass changes (a point mass at the CoG adds no inertia)
            v = p.params.vehicle
            p.params = dataclasses.replace(p.params, vehicle=dataclasses.replace(v, m=v.m + pl.mass_kg))
            return f"payload {pl.mass_kg:+g} kg at the CoG (m = {p.params.vehicle.m:g} kg)"
        import mujoco

        m = p.model
        b = m.body("frame").id
        if np.any(m.body_ipos[b]) or m.body_iquat[b][0] != 1.0:
            raise ValueError("faults.payload: expected the frame body's CoM at its origin before the payload")
        mass, c, I = payload_inertial(float(m.body_mass[b]), m.body_inertia[b].copy(), pl.mass_kg, pl.offset_m)
        w, V = np.linalg.eigh(I)
        if mass <= 0.0 or w[0] <= 0.0:
            raise ValueError(f"faults.payload.mass_kg: the frame would have mass {mass:.4g} kg and principal "
                             f"inertias {w.tolist()}; expected positive ones, got {pl.mass_kg}")
        if np.linalg.det(V) < 0:
            V[:, 0] = -V[:, 0]
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, V.ravel())
        m.body_mass[b] = mass
        m.body_ipos[b] = c
        m.body_inertia[b] = w
        m.body_iquat[b] = q
        self._set_const()
        return (f"payload {pl.mass_kg:+g} kg at {tuple(pl.offset_m)} m (frame mass {mass:.4g} kg, CoM "
                f"{tuple(round(x, 6) for x in c)} m)")

    def _imbalance(self, im) -> str:
        m = self._p.model
        b = m.body(f"rotor{im.rotor}").id
        m.body_ipos[b] = (im.offset_m, 0.0, 0.0)
        self._set_const()
        return f"rotor {im.rotor} imbalance: CoM {im.offset_m:g} m off its axis (m_r e = {m.body_mass[b] * im.offset_m:.3g} kg m)"
