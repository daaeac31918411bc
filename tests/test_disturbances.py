"""Physics facts about the seeded disturbance models (sim.disturbances) in every replay mode."""

from __future__ import annotations

import hashlib
import importlib
import json
import math

import numpy as np
import pytest
from test_sim import STARTS, bang_bang, make_plan, streams_of

from planner.trajectory import SwarmTrajectory
from sim.controller import GRAVITY_M_S2, ControllerGains
from sim.disturbances import Disturbances, draw
from sim.errors import ReplayInputError
from sim.mission_replay import MISSION_OPTIONS, WaypointRoute, validate_missions
from sim.replay import ReplayMode, ReplayOptions, replay
from sim.validate import validate
from sim.world import World

# (``import sim.replay as …`` would give the function sim/__init__ exports under that name)
replay_module = importlib.import_module("sim.replay")
mission_replay = importlib.import_module("sim.mission_replay")
H = 1.0 / 240.0  # the default physics step [s]
Z = 10.0

#: Every new model on (and the old ones, so that their draws come first).
ALL_ON = Disturbances(
    wind_n=(0.05, 0.0, 0.0),
    force_noise_std_n=0.05,
    latency_s=0.02,
    drop_probability=0.1,
    gust_std_n=0.1,
    gust_tau_s=1.5,
    position_noise_std_m=0.02,
    position_noise_tau_s=0.5,
    mass_dispersion=0.05,
    thrust_dispersion=0.1,
    seed=11,
)
#: The new models explicitly off, with non-default correlation times: taus alone act on nothing.
ZEROS = {
    "gust_std_n": 0.0,
    "gust_tau_s": 7.0,
    "position_noise_std_m": 0.0,
    "position_noise_tau_s": 0.3,
    "mass_dispersion": 0.0,
    "thrust_dispersion": 0.0,
}
NOISY = Disturbances(
    wind_n=(0.1, -0.05, 0.0),
    force_noise_std_n=0.2,
    latency_s=0.05,
    drop_probability=0.2,
    seed=7,
)
MISSION_NOISY = Disturbances(wind_n=(0.0, 0.2, 0.0), force_noise_std_n=0.1, seed=3)

#: sha256 of (positions, velocities, command_n, demand_ratio) of these replays, recorded with the
#: code before the gust/position-noise/dispersion models existed (commit aa8f921), numpy 2.4.6 on
#: x86-64. They pin "new models off ⇒ the same bits as before"; another numpy build or CPU may
#: legitimately round differently, in which case re-record them from that commit.
GOLDEN = {
    ("track", "off"): "408f5321ac45cdc40118fa36f596bdf6e321d5f9cb9f69a6e7777244ae5589f4",
    ("track", "noisy"): "cf6e7ebaaf0ab9c1412e4d16758e5e51fe8425a44a5c9ddfa4e8d667643a41ae",
    ("forces", "off"): "5ca6050a5157995af8591556eb08e954e743dd340f9e37ffc66e5c9487005250",
    ("forces", "noisy"): "2880111617f42e97c88b6455f48859fc5b54ba765e82221f452215f20035c944",
    ("mission", "noisy"): "25f17d03749af42d3b5eb9e3515578bb1cbad91aa4d53ad95108d9ec80491741",
}


def digest(run) -> str:
    h = hashlib.sha256()
    for a in (run.positions_m, run.velocities_m_s, run.command_n, run.demand_ratio):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def line_setup():
    """One vehicle flying 20 m along +x in 12 s, and the mission route of that flight."""
    forces = np.zeros((1, 13, 3))
    forces[0, :2, 0], forces[0, 10:12, 0] = 1.0, -1.0
    plan = make_plan(forces, [[0.0, 0.0, Z]])
    start = np.array([0.0, 0.0, Z])
    route = WaypointRoute(
        "u0",
        [start, start + [10.0, 0.0, 0.0], start + [20.0, 0.0, 0.0]],
        [0.0, 2.0, 2.0],
        [0.5] * 3,
        [0.0] * 3,
    )
    return plan, streams_of(plan), [route]


def fly(mode: str, dist: Disturbances, gravity: bool = False):
    """A replay of the two-vehicle bang-bang plan (track, forces) or the line mission."""
    if mode == "mission":
        plan, streams, routes = line_setup()
        opts = MISSION_OPTIONS.with_disturbances(dist)
        return validate_missions(plan, streams, routes, opts).run
    plan = make_plan(bang_bang(), STARTS, fmax=12.0 if gravity else 2.0)
    return replay(
        plan, streams_of(plan), ReplayOptions(mode=mode, disturbances=dist, gravity=gravity)
    )


class RecordingWorld(World):
    """The replay world, remembering its bodies' masses (from pybullet) and every force it was
    given."""

    made: list[RecordingWorld] = []

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        info = [self.pb.getDynamicsInfo(b, -1, physicsClientId=self.cid) for b in self.bodies]
        self.masses = np.array([i[0] for i in info])
        self.applied: list[np.ndarray] = []
        RecordingWorld.made.append(self)

    def step(self, forces: np.ndarray, pos: np.ndarray) -> None:
        self.applied.append(np.array(forces, dtype=float))
        super().step(forces, pos)


@pytest.fixture
def worlds(monkeypatch):
    RecordingWorld.made = []
    monkeypatch.setattr(replay_module, "World", RecordingWorld)
    monkeypatch.setattr(mission_replay, "World", RecordingWorld)
    return RecordingWorld.made


# --- the Gauss–Markov process ---------------------------------------------------------------


@pytest.mark.parametrize("which", ["gust", "position"])
def test_gauss_markov_has_the_stated_std_and_correlation_time(which):
    sigma, tau, h, n, s = 0.7, 0.5, 0.01, 50, 20_000
    if which == "gust":
        dist = Disturbances(gust_std_n=sigma, gust_tau_s=tau, seed=5)
        x = draw(dist, n, 2, s, step_s=h).gust_n
    else:
        dist = Disturbances(position_noise_std_m=sigma, position_noise_tau_s=tau, seed=5)
        x = draw(dist, n, 2, s, step_s=h).position_error_m
    assert x is not None and x.shape[0] == n and x.shape[2] == 3
    t_total = 3 * n * x.shape[1] * h  # channel-seconds
    # Sample variance of an OU record of length T: Var(ŝ²)/σ⁴ ≈ (2/T)∫ρ²du = 2τ/T, so
    # ŝ/σ has std ≈ sqrt(τ/(2T)) (here 0.3 %); 5 of those is the tolerance.
    std = float(np.sqrt(np.mean(x**2)))
    assert std == pytest.approx(sigma, rel=5 * math.sqrt(tau / (2 * t_total)))
    # Lag-τ autocorrelation exp(−1): Bartlett's formula for an AR(1) with φ = exp(−h/τ) at lag
    # L = τ/h gives Var(r̂_L) ≈ (τ/T)(1 − 3e⁻²) (here std 0.003); tolerance 5 of those.
    lag = round(tau / h)
    r = float(np.mean(x[:, :-lag] * x[:, lag:]) / np.mean(x**2))
    assert r == pytest.approx(
        math.exp(-1.0), abs=5 * math.sqrt(tau / t_total * (1 - 3 / math.e**2))
    )
    # A white process (no memory) would fail: the lag-one correlation is exp(−h/τ).
    r1 = float(np.mean(x[:, :-1] * x[:, 1:]) / np.mean(x**2))
    assert r1 == pytest.approx(math.exp(-h / tau), abs=0.002)


def test_gauss_markov_starts_stationary_and_follows_its_recursion():
    sigma, tau = 0.4, 2.0
    dist = Disturbances(gust_std_n=sigma, gust_tau_s=tau, seed=9)
    x = draw(dist, 3000, 1, 40, step_s=H).gust_n
    assert x is not None
    # x_0 over 9000 independent channels: std of ŝ/σ is 1/sqrt(2·9000) = 0.75 %; 5 of those.
    # A process started at 0 (not stationary) would have x_0 = 0 here.
    assert float(np.sqrt(np.mean(x[:, 0] ** 2))) == pytest.approx(sigma, rel=0.04)
    assert float(np.sqrt(np.mean(x[:, -1] ** 2))) == pytest.approx(sigma, rel=0.04)
    # Exactly the stated recursion, stepped at h, from one standard_normal((N, S, 3)) draw.
    w = np.random.default_rng(9).standard_normal((3000, 40, 3))
    a = math.exp(-H / tau)
    np.testing.assert_allclose(x[:, 0], sigma * w[:, 0], rtol=1e-15, atol=0)
    innovation = (x[:, 1:] - a * x[:, :-1]) / (sigma * math.sqrt(1 - a * a))
    np.testing.assert_allclose(innovation, w[:, 1:], rtol=0, atol=1e-9)


# --- seeding and the draw order -------------------------------------------------------------


def old_draw(dist: Disturbances, n: int, m: int, s: int):
    """The draws as they were before the new models (drops, then force noise)."""
    rng = np.random.default_rng(int(dist.seed))
    received = np.ones((n, m), dtype=bool)
    if dist.drop_probability > 0.0:
        received = rng.random((n, m)) >= dist.drop_probability
        received[:, 0] = True
    noise = None
    if dist.force_noise_std_n > 0.0:
        noise = rng.normal(0.0, dist.force_noise_std_n, size=(n, s, 3))
    return received, noise


@pytest.mark.parametrize("old", [Disturbances(), NOISY, Disturbances(drop_probability=0.3)])
def test_new_draws_come_after_the_old_ones_in_the_documented_order(old):
    n, m, s = 3, 41, 500
    ref_received, ref_noise = old_draw(old, n, m, s)
    off = draw(Disturbances(**{**old.to_dict(), **ZEROS}), n, m, s)  # old signature
    assert np.array_equal(off.received, ref_received)
    assert (off.noise_n is None) == (ref_noise is None)
    assert ref_noise is None or np.array_equal(off.noise_n, ref_noise)
    assert off.mass_factor is off.thrust_factor is off.gust_n is off.position_error_m is None
    new = {"gust_std_n": 0.3, "position_noise_std_m": 0.1}
    new |= {"mass_dispersion": 0.1, "thrust_dispersion": 0.2}
    on = draw(Disturbances(**{**old.to_dict(), **new}), n, m, s, step_s=H)
    assert np.array_equal(on.received, ref_received)
    assert ref_noise is None or np.array_equal(on.noise_n, ref_noise)
    # Replay the generator: the old draws, then mass, thrust, gusts, position errors.
    rng = np.random.default_rng(old.seed)
    if old.drop_probability > 0.0:
        rng.random((n, m))
    if old.force_noise_std_n > 0.0:
        rng.normal(0.0, old.force_noise_std_n, size=(n, s, 3))
    assert np.array_equal(on.mass_factor, rng.uniform(1.0 - 0.1, 1.0 + 0.1, n))
    assert np.array_equal(on.thrust_factor, rng.uniform(1.0 - 0.2, 1.0 + 0.2, n))
    w_gust, w_pos = rng.standard_normal((n, s, 3)), rng.standard_normal((n, s + 1, 3))
    assert on.gust_n is not None and on.position_error_m is not None
    assert np.array_equal(on.gust_n[:, 0], 0.3 * w_gust[:, 0])
    assert np.array_equal(on.position_error_m[:, 0], 0.1 * w_pos[:, 0])


@pytest.mark.parametrize(
    ("mode", "name", "dist", "gravity"),
    [
        ("track", "off", Disturbances(), False),
        ("track", "noisy", NOISY, True),
        ("forces", "off", Disturbances(), False),
        ("forces", "noisy", NOISY, False),
        ("mission", "noisy", MISSION_NOISY, False),
    ],
)
def test_new_models_off_replay_bit_for_bit_as_before(mode, name, dist, gravity):
    zeros = Disturbances(**{**dist.to_dict(), **ZEROS})
    assert zeros.active == dist.active
    a, b = fly(mode, dist, gravity), fly(mode, zeros, gravity)
    assert digest(a) == digest(b) == GOLDEN[(mode, name)]


@pytest.mark.parametrize("mode", ["track", "forces", "mission"])
def test_same_seed_same_replay_other_seed_another(mode):
    a, b, c = fly(mode, ALL_ON), fly(mode, ALL_ON), fly(mode, ALL_ON.with_seed(12))
    assert digest(a) == digest(b) != digest(c)
    assert digest(a) != digest(fly(mode, Disturbances(**{**ALL_ON.to_dict(), **ZEROS})))


def test_document_carries_the_new_fields():
    doc = ALL_ON.to_dict()
    assert {k: doc[k] for k in ZEROS} == {
        "gust_std_n": 0.1,
        "gust_tau_s": 1.5,
        "position_noise_std_m": 0.02,
        "position_noise_tau_s": 0.5,
        "mass_dispersion": 0.05,
        "thrust_dispersion": 0.1,
    }
    assert Disturbances(**doc) == ALL_ON and json.dumps(doc, allow_nan=False)
    assert not Disturbances().active and not Disturbances(**ZEROS).active
    for field in ("gust_std_n", "position_noise_std_m", "mass_dispersion", "thrust_dispersion"):
        assert Disturbances(**{field: 0.01}).active


# --- position-estimate noise ----------------------------------------------------------------


def predicted_rms(sigma: float, tau: float, gains: ControllerGains, gain: float) -> float:
    """Per-axis RMS of y = p − p_ref when an OU process x (std σ, correlation time τ) drives the
    PD loop as ÿ + kd ẏ + kp y = −gain·x.

    Position noise e: the loop closes on p + e and the velocity estimate is exact, so only the
    position gain sees e (gain = kp); a gust force g: gain = −1/m. Then y = T x with T =
    gain/(s² + kd s + kp), and Var y is |T(jω)|² times x's spectrum 2σ²τ/(1 + ω²τ²), integrated
    over ω (numerically)."""
    kp, kd = gains.kp, gains.kd
    w = np.concatenate([[0.0], np.geomspace(1e-5, 1e5, 400_001)])
    t2 = gain**2 / ((kp - w**2) ** 2 + kd**2 * w**2)
    spectrum = 2 * sigma**2 * tau / (1 + (w * tau) ** 2)
    return math.sqrt(float(np.trapezoid(t2 * spectrum, w)) / math.pi)


@pytest.mark.parametrize("tau", [1.0, 0.1])
def test_position_noise_raises_track_error_as_the_loop_predicts(tau, monkeypatch):
    sigma, settle = 0.05, 60.0
    plan = make_plan(bang_bang(), STARTS)
    streams = streams_of(plan)
    dist = Disturbances(position_noise_std_m=sigma, position_noise_tau_s=tau, seed=2)
    clean = replay(plan, streams, ReplayOptions(settle_s=settle))
    assert clean.tracking_error_m.max() < 1e-9  # without noise: physics is exact
    seen = []
    real = replay_module.demanded_force

    def spy(mass, p, *args):
        seen.append(np.array(p))
        return real(mass, p, *args)

    monkeypatch.setattr(replay_module, "demanded_force", spy)
    run = replay(plan, streams, ReplayOptions(disturbances=dist, settle_s=settle))
    # The controller saw p + e, exactly the drawn error; the run records the true p.
    n_steps = len(run.t_s) - 1
    e = draw(dist, 2, len(streams[0].t_s), n_steps, step_s=H).position_error_m
    assert e is not None and len(seen) == n_steps
    sensed = (run.positions_m + e)[:, :-1].swapaxes(0, 1)  # (S, N, 3) like the calls
    np.testing.assert_array_equal(np.stack(seen), sensed)
    # Per-axis RMS after the first 3 s against the linear prediction (0.78σ at τ = 1 s: the loop
    # follows slow noise; 0.35σ at τ = 0.1 s: it filters fast noise). Over 6 axes × 67 s the
    # sample variance has relative std ≈ sqrt(2τ/T) ≤ 7 %, the RMS half that; tolerance 15 %.
    # (A loop that also fed e through kd would predict 1.29× and 1.9× these: both fail.)
    err = (run.positions_m - run.reference_m)[:, run.t_s > 3.0]
    rms = float(np.sqrt(np.mean(err**2)))
    gains = ControllerGains()
    assert rms == pytest.approx(predicted_rms(sigma, tau, gains, gains.kp), rel=0.15)


def test_gusts_push_forces_mode_by_exactly_their_double_integral():
    # Open loop, the gust g_k held over physics step k adds δv_{k+1} = δv_k + h g_k/m and
    # δp_{k+1} = δp_k + h δv_k + h² g_k/(2m) to the plan's exact zoh motion.
    plan = make_plan(bang_bang(), STARTS)
    dist = Disturbances(gust_std_n=0.2, gust_tau_s=0.7, seed=13)
    run = replay(plan, streams_of(plan), ReplayOptions(mode=ReplayMode.FORCES, disturbances=dist))
    g = draw(dist, 2, len(streams_of(plan)[0].t_s), len(run.t_s) - 1, step_s=H).gust_n
    assert g is not None
    m = plan.scenario.mass_kg[:, None]
    dp, dv = np.zeros((2, len(run.t_s), 3)), np.zeros(3)
    for k in range(len(run.t_s) - 1):
        dp[:, k + 1] = dp[:, k] + H * dv + H * H / (2 * m) * g[:, k]
        dv = dv + H * g[:, k] / m
    assert np.abs(dp).max() > 0.05  # they do push
    np.testing.assert_allclose(run.positions_m - run.reference_m, dp, rtol=0, atol=1e-9)


def test_gusts_raise_track_error_as_the_loop_predicts():
    # The PD loop against a gust force g: ÿ + kd ẏ + kp y = g/m. Over 6 axes × 67 s the sample
    # variance has relative std ≈ sqrt(2τ/T) = 5 % at τ = 0.5 s (the RMS half that); tol. 15 %.
    sigma, tau, settle = 0.3, 0.5, 60.0
    plan = make_plan(bang_bang(), STARTS)
    dist = Disturbances(gust_std_n=sigma, gust_tau_s=tau, seed=21)
    run = replay(plan, streams_of(plan), ReplayOptions(disturbances=dist, settle_s=settle))
    err = (run.positions_m - run.reference_m)[:, run.t_s > 3.0]
    rms = float(np.sqrt(np.mean(err**2)))
    m = float(plan.scenario.mass_kg[0])
    assert rms == pytest.approx(predicted_rms(sigma, tau, ControllerGains(), 1.0 / m), rel=0.15)
    # In a mission, the gusts push the vehicle off its straight line, and the pilot pulls back.
    lateral = fly("mission", dist).positions_m[0, :, 1]
    assert 0.005 < np.abs(lateral).max() < 0.5


def test_position_noise_leaves_forces_mode_untouched():
    noisy = Disturbances(position_noise_std_m=0.5, position_noise_tau_s=0.2, seed=4)
    assert digest(fly("forces", noisy)) == GOLDEN[("forces", "off")]


def test_mission_pilots_get_the_noisy_position(monkeypatch):
    seen: list[list[np.ndarray]] = []
    real = mission_replay.make_pilot

    class Spy:
        def __init__(self, pilot) -> None:
            self.pilot, self.positions = pilot, []
            seen.append(self.positions)

        @property
        def reached_s(self):
            return self.pilot.reached_s

        @property
        def done(self) -> bool:
            return self.pilot.done

        def command(self, t, p):
            self.positions.append(np.array(p))
            return self.pilot.command(t, p)

    monkeypatch.setattr(mission_replay, "make_pilot", lambda *a, **k: Spy(real(*a, **k)))
    dist = Disturbances(position_noise_std_m=0.1, position_noise_tau_s=1.0, seed=6)
    plan, streams, routes = line_setup()
    rep = validate_missions(plan, streams, routes, MISSION_OPTIONS.with_disturbances(dist))
    run = rep.run
    duration = plan.scenario.horizon.duration_s
    cap_s = mission_replay.CAP_FACTOR * duration + mission_replay.CAP_EXTRA_S
    cap = int(math.ceil(cap_s * 240.0 - 1e-9))
    e = draw(dist, 1, 1, cap, step_s=H).position_error_m
    assert e is not None
    got = np.stack(seen[0])
    assert len(got) == len(run.t_s)  # one command per physics sample, the last included
    np.testing.assert_array_equal(got, run.positions_m[0] + e[0, : len(got)])
    # The pilot chases its estimate: the true path wanders off the x axis.
    clean = fly("mission", Disturbances())
    assert np.abs(clean.positions_m[0, :, 1:] - [0.0, Z]).max() < 1e-9
    assert np.abs(run.positions_m[0, :, 1:] - [0.0, Z]).max() > 0.02


# --- mass and thrust dispersion -------------------------------------------------------------


def spread_plan(n: int = 6, fmax: float = 2.0):
    """``n`` vehicles 6 m apart, each pushed along +x for 2 s and braked (ends at rest)."""
    forces = np.zeros((n, 7, 3))
    forces[:, :2, 0], forces[:, 2:4, 0] = 1.5, -1.5
    return make_plan(forces, [[0.0, 6.0 * i, Z] for i in range(n)], fmax=fmax)


@pytest.mark.parametrize("mode", ["track", "forces", "mission"])
def test_mass_dispersion_sets_the_pybullet_body_masses(mode, worlds):
    delta = 0.2
    dist = Disturbances(mass_dispersion=delta, seed=1)
    if mode == "mission":
        run = fly("mission", dist)
        plan = line_setup()[0]
    else:
        plan = spread_plan()
        run = replay(plan, streams_of(plan), ReplayOptions(mode=mode, disturbances=dist))
    m = plan.scenario.mass_kg
    (world,) = worlds
    assert run.true_mass_kg is not None
    np.testing.assert_allclose(world.masses, run.true_mass_kg, rtol=1e-12)
    assert np.all(np.abs(world.masses / m - 1.0) <= delta)
    assert np.array_equal(run.true_mass_kg, m * draw(dist, len(m), 1, 1).mass_factor)
    if len(m) > 1:
        assert np.all(world.masses != m) and len(set(world.masses.tolist())) == len(m)


def test_mass_dispersion_physics_forces_mode_with_gravity():
    # Open loop, the plan's forces plus the nominal hover thrust m g on bodies of true mass m':
    # a = F/m' + g (m/m' − 1) ẑ, so from rest p − p0 = (p_plan − p0) m/m' + g (m/m' − 1) t²/2 ẑ
    # exactly under the held forces (the leapfrog offset uses the true mass).
    plan = spread_plan(fmax=15.0)
    dist = Disturbances(mass_dispersion=0.1, seed=3)
    opts = ReplayOptions(mode=ReplayMode.FORCES, disturbances=dist, gravity=True)
    run = replay(plan, streams_of(plan), opts)
    ratio = (plan.scenario.mass_kg / run.true_mass_kg)[:, None]
    p0, t = run.positions_m[:, :1], run.t_s
    want = p0 + (run.reference_m - p0) * ratio[..., None]
    want[..., 2] += 0.5 * GRAVITY_M_S2 * (ratio - 1.0) * t**2
    assert np.abs(run.positions_m - want).max() < 1e-6
    _, v_plan, _ = SwarmTrajectory.from_plan(plan).state_at(t)
    v_want = v_plan * ratio[..., None]
    v_want[..., 2] += GRAVITY_M_S2 * (ratio - 1.0) * t
    assert np.abs(run.velocities_m_s - v_want).max() < 1e-6


def test_mass_dispersion_controller_keeps_the_nominal_mass():
    # Hovering with gravity, the PD loop supplies the nominal hover thrust m g, so a body of true
    # mass m' settles where m kp (z_ref − z) = (m' − m) g.
    plan = make_plan(np.zeros((2, 6, 3)), STARTS, fmax=15.0)
    dist = Disturbances(mass_dispersion=0.05, seed=8)
    opts = ReplayOptions(disturbances=dist, gravity=True, settle_s=10.0)
    run = replay(plan, streams_of(plan), opts)
    m = plan.scenario.mass_kg
    sag = (run.true_mass_kg - m) * GRAVITY_M_S2 / (m * ControllerGains().kp)
    assert np.abs(sag).min() > 0.005
    np.testing.assert_allclose(
        run.reference_m[:, -1, 2] - run.positions_m[:, -1, 2], sag, atol=1e-5
    )


@pytest.mark.parametrize("mode", ["track", "forces", "mission"])
def test_thrust_dispersion_saturates_at_the_true_limit(mode, worlds):
    # seed 32 draws true limits of 1.32 N and 2.14 N (nominal 2 N): u0 cannot give the 1.5 N
    # the plan needs.
    dist = Disturbances(thrust_dispersion=0.5, seed=32)
    if mode == "mission":
        run = fly("mission", dist)
    else:
        plan = make_plan(bang_bang(), STARTS)
        run = replay(plan, streams_of(plan), ReplayOptions(mode=mode, disturbances=dist))
    limit = run.true_max_force_n
    assert limit is not None
    np.testing.assert_array_equal(
        limit, run.max_force_n * draw(dist, len(limit), 1, 1).thrust_factor
    )
    produced = np.linalg.norm(run.command_n, axis=-1)
    assert np.all(produced <= limit[:, None] * (1 + 1e-12))
    applied = np.linalg.norm(np.stack(worlds[0].applied, axis=1), axis=-1)  # what pybullet got
    assert np.all(applied <= limit[:, None] * (1 + 1e-12))
    if mode != "mission":  # u0 is clipped at its true limit, u1 gets what it asks for
        assert limit[0] < 1.5 < 2.0 < limit[1]
        assert produced[0].max() == pytest.approx(limit[0], rel=1e-12)
        assert produced[1].max() == pytest.approx(1.5, rel=1e-3)


def test_thrust_dispersion_keeps_the_max_force_check_nominal():
    plan = make_plan(bang_bang(), STARTS)
    streams = streams_of(plan)
    base = validate(plan, streams)
    reports = [
        validate(plan, streams, ReplayOptions(disturbances=Disturbances(**kw)))
        for kw in ({}, {"thrust_dispersion": 0.5, "seed": 5}, {"thrust_dispersion": 0.5, "seed": 3})
    ]
    base, strong, weak = reports
    values = [next(c for c in r.checks if c.name == "max_force").value for r in reports]
    # The same ratio against the nominal limit whatever the true one (what the stream asks for):
    # seed 5's true limits 2.61 N and 2.62 N never show more, seed 3's 1.17 N and 1.47 N are
    # not excused.
    assert values[0] == values[1] == values[2] == pytest.approx(0.75)
    assert base.passed and strong.passed
    assert np.linalg.norm(strong.run.command_n, axis=-1).max() == pytest.approx(1.5, rel=1e-3)
    assert strong.run.true_max_force_n.min() > 2.6 and weak.run.true_max_force_n.max() < 1.5
    # The weak vehicles are clipped below the 1.5 N asked: they fall behind.
    assert not weak.passed and "tracking_error" in weak.failed_checks


# --- refusals -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("gust_std_n", -0.1),
        ("gust_std_n", math.nan),
        ("gust_std_n", math.inf),
        ("gust_std_n", "0.1"),
        ("gust_std_n", True),
        ("gust_tau_s", 0.0),
        ("gust_tau_s", -2.0),
        ("gust_tau_s", math.inf),
        ("position_noise_std_m", -1e-3),
        ("position_noise_std_m", math.inf),
        ("position_noise_tau_s", 0.0),
        ("position_noise_tau_s", math.nan),
        ("mass_dispersion", 1.0),
        ("mass_dispersion", -0.01),
        ("mass_dispersion", math.nan),
        ("thrust_dispersion", 1.0),
        ("thrust_dispersion", 2.5),
        ("thrust_dispersion", None),
    ],
)
def test_bad_values_are_refused_naming_the_field(field, value):
    with pytest.raises(ReplayInputError) as err:
        Disturbances(**{field: value})
    assert err.value.field == f"disturbances.{field}"
    assert field in str(err.value)


def test_gusts_and_position_noise_need_the_physics_step():
    for dist in (Disturbances(gust_std_n=0.1), Disturbances(position_noise_std_m=0.1)):
        with pytest.raises(ReplayInputError) as err:
            draw(dist, 2, 3, 10)
        assert err.value.field == "step_s"
        with pytest.raises(ReplayInputError):
            draw(dist, 2, 3, 10, step_s=0.0)
    assert draw(Disturbances(mass_dispersion=0.1), 2, 3, 10).mass_factor is not None
