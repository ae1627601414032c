"""Brute-force numpy twins of warpgran's fast algorithms (test oracles; slow by design).

* :func:`brute_force_neighbors` -- every grain-grain and grain-wall-particle pair within R_i + R_j + skin, by
  an O(N^2) distance matrix per world;
* :func:`brute_force_deep_wall_overlap` -- the first grain whose centre lies inside a wall particle of its
  world, by every grain-wall distance of each world;
* :func:`brute_force_deep_grain_overlap` -- the first pair of grains of one world with one's centre inside the
  other, by every grain-grain distance of each world;
* :class:`ReferenceSimulator` -- LAMMPS's algorithm written out independently of the Warp kernels: full 3D
  vectors with ``fix enforce2d`` applied after the forces, a half neighbour list (each pair once, i < j, with
  f_j -= F like LAMMPS ``newton_pair on``), the history in a dict keyed by the pair, the two half-kicks of
  ``fix nve/sphere`` and the setup force evaluation without history update. A wall particle contact has
  LAMMPS's m_eff: the grain's mass (``fix freeze``), or with the model's ``wall_mass`` reading "particle" m_i m_w /
  (m_i + m_w) (``fix move`` alone). It does not share a line with :mod:`warpgran.contact` or
  :mod:`warpgran.integrate`.
"""

import math

import numpy as np

__all__ = ["brute_force_neighbors", "brute_force_deep_wall_overlap", "brute_force_deep_grain_overlap",
           "ReferenceSimulator"]


def brute_force_deep_wall_overlap(gx, gr, gworld, wx, wr, wworld):
    """Twin of :func:`warpgran.model.deep_wall_overlap`: for each world in increasing id, the grains in index
    order against the wall particles in index order; the first pair with R_i + R_j - |x_i - x_j| > R_i, as
    ``(i, j, overlap)``, or None."""
    gx, wx = np.asarray(gx, dtype=np.float64), np.asarray(wx, dtype=np.float64)
    gr, wr = np.asarray(gr, dtype=np.float64), np.asarray(wr, dtype=np.float64)
    for world in np.unique(gworld):
        gi = np.flatnonzero(np.asarray(gworld) == world)
        wi = np.flatnonzero(np.asarray(wworld) == world)
        for i in gi:
            overlap = gr[i] + wr[wi] - np.linalg.norm(gx[i] - wx[wi], axis=-1)
            bad = np.flatnonzero(overlap > gr[i])
            if bad.size:
                return int(i), int(wi[bad[0]]), float(overlap[bad[0]])
    return None


def brute_force_deep_grain_overlap(gx, gr, gworld):
    """Twin of :func:`warpgran.model.deep_grain_overlap`: for each world in increasing id, the grains i in index
    order against the later grains j of that world in index order; the first pair with R_i + R_j - |x_i - x_j| >
    min(R_i, R_j), as ``(i, j, overlap)``, or None."""
    gx, gr = np.asarray(gx, dtype=np.float64), np.asarray(gr, dtype=np.float64)
    gworld = np.asarray(gworld)
    for world in np.unique(gworld):
        gi = np.flatnonzero(gworld == world)
        for k, i in enumerate(gi):
            j = gi[k + 1:]
            overlap = gr[i] + gr[j] - np.linalg.norm(gx[i] - gx[j], axis=-1)
            bad = np.flatnonzero(overlap > np.minimum(gr[i], gr[j]))
            if bad.size:
                return int(i), int(j[bad[0]]), float(overlap[bad[0]])
    return None


def brute_force_neighbors(model, x: np.ndarray, active: np.ndarray, skin: float, half: bool = False) -> list[set[int]]:
    """Partners of each grain: grains j != i (j > i with ``half``) and wall particles (as N + b) of the same
    world with |x_i - x_j| < R_i + R_j + skin. Inactive grains have none and are nobody's partner."""
    n = model.grain_count
    r = model.grain_radius_np
    world = model.grain_world_np
    wx, wr, ww = model.wall_position_np, model.wall_radius_np, model.wall_world_np
    out = [set() for _ in range(n)]
    for i in range(n):
        if not active[i]:
            continue
        d = np.linalg.norm(x - x[i], axis=1)
        ok = (d < r[i] + r + skin) & (world == world[i]) & (active != 0)
        ok[i] = False
        if half:
            ok[: i + 1] = False
        out[i].update(np.flatnonzero(ok).tolist())
        if len(wx):
            dw = np.linalg.norm(wx - x[i], axis=1)
            okw = (dw < r[i] + wr + skin) & (ww == world[i])
            out[i].update((n + np.flatnonzero(okw)).tolist())
    return out


def _hertz_history_3d(delx, vr, wr_sum, radsum, radi, radj, meff, p, shear, dt, update, plane=False):
    """One LAMMPS gran/hertz/history contact in 3D (pair_gran_hertz_history.cpp / fix_wall_gran.cpp)."""
    kn, kt, gamman, gammat, xmu = p
    rsq = float(delx @ delx)
    r = math.sqrt(rsq)
    rinv = 1.0 / r
    rsqinv = 1.0 / rsq
    vnnr = float(vr @ delx)
    vn = delx * vnnr * rsqinv
    vt = vr - vn
    wr = wr_sum * rinv
    damp = meff * gamman * vnnr * rsqinv
    ccel = kn * (radsum - r) * rinv - damp
    polyhertz = math.sqrt((radsum - r) * radi) if plane else math.sqrt((radsum - r) * radi * radj / radsum)
    ccel *= polyhertz
    # LAMMPS: vtr1 = vt1 - (delz*wr2 - dely*wr3), and cyclically
    vtr = vt - np.array([delx[2] * wr[1] - delx[1] * wr[2], delx[0] * wr[2] - delx[2] * wr[0],
                         delx[1] * wr[0] - delx[0] * wr[1]])
    if update:
        shear = shear + vtr * dt
    shrmag = float(np.linalg.norm(shear))
    rsht = float(shear @ delx) * rsqinv
    if update:
        shear = shear - rsht * delx
    fs = -polyhertz * (kt * shear + meff * gammat * vtr)
    fsm = float(np.linalg.norm(fs))
    fn = xmu * abs(ccel * r)
    if fsm > fn:
        if shrmag != 0.0:
            shear = (fn / fsm) * (shear + meff * gammat * vtr / kt) - meff * gammat * vtr / kt
            fs = fs * (fn / fsm)
        else:
            fs = np.zeros(3)
    force = delx * ccel + fs
    tor = rinv * np.cross(delx, fs)
    return force, tor, shear


class ReferenceSimulator:
    """LAMMPS-order velocity Verlet with gran/hertz/history, in numpy (see module docstring).

    Built from a :class:`warpgran.model.Model` and its initial state; ``control`` supplies the active mask
    and vibration settings (host copies are taken). ``x``, ``v``, ``omega`` are (N, 3) arrays at the current
    full step, ``f`` and ``torque`` the forces of that step. ``waveforms`` {world: (waveform, start_step,
    fill_seed)}: those worlds' walls follow a lab waveform instead, evaluated by its host closed form
    (:meth:`warpgran.waveforms.Waveform.motion`). ``wall_work`` (R,): the walls' work on the grains, the sum over
    every force evaluation (the setup's included) of F_wall,y v_wall dt, summed here in float64 pair by pair.
    """

    def __init__(self, model, state, control, dt: float, waveforms=None):
        self.m = model
        self.dt = dt
        n = model.grain_count
        self.x = np.zeros((n, 3))
        self.v = np.zeros((n, 3))
        self.omega = np.zeros((n, 3))
        self.x[:, :2] = state.x.numpy()
        self.v[:, :2] = state.v.numpy()
        self.omega[:, 2] = state.omega.numpy()
        self.active = control.grain_active.numpy().copy()
        if model.features.moving_walls:
            self.amp = control.vibration_amplitude.numpy()
            self.freq = control.vibration_frequency.numpy()
            self.start_step = control.vibration_start_step.numpy()
        self.mass = model.grain_mass_np
        self.wall_mass = model.wall_mass_np if model.features.wall_mass.value == "particle" else None
        self.radius = model.grain_radius_np
        self.inertia = 0.4 * self.mass * self.radius**2
        self.params = model.pair_params_np
        self.nmat = model.material_count
        self.history: dict[tuple, np.ndarray] = {}
        self.waveforms = waveforms or {}
        self.wall_work = np.zeros(model.world_count)
        self.steps = 0
        self.f, self.torque = self._forces(update=False)

    def wall_state(self, b: int, t: float):
        pos = np.array([*self.m.wall_position_np[b], 0.0])
        vel = np.zeros(3)
        if self.m.features.moving_walls and self.m.wall_moving_np[b]:
            w = self.m.wall_world_np[b]
            if w in self.waveforms:
                wave, start, seed = self.waveforms[w]
                y, v, _ = wave.motion((round(t / self.dt) - int(start)) * self.dt, fill_seed=seed)
                pos[1] += float(y)
                vel[1] = float(v)
                return pos, vel
            a = self.amp[w % len(self.amp)]
            om = 2.0 * math.pi * self.freq[w % len(self.freq)]
            ph = om * ((round(t / self.dt) - int(self.start_step[w % len(self.start_step)])) * self.dt)
            pos[1] += a * math.sin(ph)
            vel[1] = a * om * math.cos(ph)
        return pos, vel

    def _forces(self, update: bool):
        m, n = self.m, self.m.grain_count
        t = self.steps * self.dt
        f = np.zeros((n, 3))
        tq = np.zeros((n, 3))
        mat = m.grain_material_np
        world = m.grain_world_np
        touching = set()
        act = np.flatnonzero(self.active)
        for a_idx, i in enumerate(act):
            for j in act[a_idx + 1:]:
                if world[j] != world[i]:
                    continue
                delx = self.x[i] - self.x[j]
                radsum = self.radius[i] + self.radius[j]
                if delx @ delx >= radsum * radsum:
                    continue
                key = ("g", i, j)
                touching.add(key)
                meff = self.mass[i] * self.mass[j] / (self.mass[i] + self.mass[j])
                wr = self.radius[i] * self.omega[i] + self.radius[j] * self.omega[j]
                p = self.params[mat[i] * self.nmat + mat[j]]
                force, tor, s = _hertz_history_3d(delx, self.v[i] - self.v[j], wr, radsum, self.radius[i],
                                                  self.radius[j], meff, p, self.history.get(key, np.zeros(3)),
                                                  self.dt, update)
                self.history[key] = s
                f[i] += force
                f[j] -= force
                tq[i] -= self.radius[i] * tor
                tq[j] -= self.radius[j] * tor
            for b in range(m.wall_particle_count):
                if m.wall_world_np[b] != world[i]:
                    continue
                pos, vel = self.wall_state(b, t)
                delx = self.x[i] - pos
                radsum = self.radius[i] + m.wall_radius_np[b]
                if delx @ delx >= radsum * radsum:
                    continue
                key = ("w", i, b)
                touching.add(key)
                p = self.params[mat[i] * self.nmat + m.wall_material_np[b]]
                meff = self.mass[i]  # fix freeze: the grain's own mass
                if self.wall_mass is not None:  # fix move alone: the pair's reduced mass
                    meff = self.mass[i] * self.wall_mass[b] / (self.mass[i] + self.wall_mass[b])
                force, tor, s = _hertz_history_3d(delx, self.v[i] - vel, self.radius[i] * self.omega[i], radsum,
                                                  self.radius[i], m.wall_radius_np[b], meff, p,
                                                  self.history.get(key, np.zeros(3)), self.dt, update)
                self.history[key] = s
                f[i] += force
                tq[i] -= self.radius[i] * tor
                self.wall_work[world[i]] += force[1] * vel[1] * self.dt
            for k in range(m.plane_count):
                nrm = np.array([*m.plane_normal_np[k], 0.0])
                dist = float((self.x[i, :2] - m.plane_point_np[k]) @ m.plane_normal_np[k])
                if dist * dist > self.radius[i] ** 2 or dist <= 0.0:
                    continue
                key = ("p", i, k)
                touching.add(key)
                p = self.params[mat[i] * self.nmat + m.plane_material_np[k]]
                force, tor, s = _hertz_history_3d(nrm * dist, self.v[i].copy(), self.radius[i] * self.omega[i],
                                                  self.radius[i], self.radius[i], self.radius[i], self.mass[i], p,
                                                  self.history.get(key, np.zeros(3)), self.dt, update, plane=True)
                self.history[key] = s
                f[i] += force
                tq[i] -= self.radius[i] * tor
        self.history = {k: s for k, s in self.history.items() if k in touching}
        f[:, :2] += self.mass[:, None] * np.asarray(m.gravity)[None, :]
        f[self.active == 0] = 0.0
        tq[self.active == 0] = 0.0
        # fix enforce2d
        f[:, 2] = 0.0
        tq[:, :2] = 0.0
        return f, tq

    def step(self):
        """One LAMMPS step: initial_integrate, forces (with history update), enforce2d, final_integrate."""
        dtf = 0.5 * self.dt
        on = self.active != 0
        self.v[on] += dtf * self.f[on] / self.mass[on, None]
        self.omega[on] += (dtf / 0.4) * self.torque[on] / (self.radius[on] ** 2 * self.mass[on])[:, None]
        self.x[on] += self.dt * self.v[on]
        self.steps += 1
        self.f, self.torque = self._forces(update=True)
        self.v[on] += dtf * self.f[on] / self.mass[on, None]
        self.omega[on] += (dtf / 0.4) * self.torque[on] / (self.radius[on] ** 2 * self.mass[on])[:, None]
        self.v[:, 2] = 0.0
        self.omega[:, :2] = 0.0


def contact_ode(m_eff, r_eff, v, kn=2.0e5, gamma_n=500.0, m_damp=None):
    """Normal contact ODE m delta'' = -sqrt(delta R)(kn delta + m_d gamma_n delta'), delta(0) = 0, delta'(0) = v,
    integrated to delta = 0 (DOP853, rtol 1e-12): returns (COR, contact time). ``m_eff`` is the inertia m of the
    relative motion and ``m_damp`` the dashpot's m_d, by default the same (they differ for a grain against a wall
    particle with the ``particle`` wall-mass reading: m = m_grain, m_d = m_grain m_w / (m_grain + m_w)). The
    high-accuracy reference of the collision tests and of tools/work_precision.py (scipy, a test dependency,
    imported here)."""
    from scipy.integrate import solve_ivp

    m_d = m_eff if m_damp is None else m_damp

    def rhs(t, y):
        d, dd = y
        h = math.sqrt(max(d, 0.0) * r_eff)
        return [dd, -h * (kn * d + m_d * gamma_n * dd) / m_eff]

    def end(t, y):
        return y[0]

    end.terminal, end.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 10.0), [1e-300, v], method="DOP853", rtol=1e-12, atol=1e-16, events=end)
    t_end = sol.t_events[0][0]
    return -sol.y_events[0][0][1] / v, t_end
