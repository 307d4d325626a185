"""Housing FEM: topology, maps, damping, calibration (Table 4, Sec. 5.1) and the reduced model."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg as sla

from shfes_opt.components import housing as hsg
from shfes_opt.components import housing_modes as modes
from shfes_opt.inputs.data import DEFAULT_MODEL
from shfes_opt.inputs.model import load_model

MODELS = DEFAULT_MODEL.parent
#: The default model (one I-beam section and one wall strip, large stiffness factors) and the near-1 variant
#: (member sections for which the calibration needs factors near 1).
MODEL_FILES = (DEFAULT_MODEL, MODELS / "shfes-100kwh-near1.toml")

WEIGHT_N = 5443 * 9.81          # Table 1's mass; the model files' calibration load
#: Table 4 and Sec. 5.1 (the model files' [housing.calibration] must say the same: test below)
TARGETS = modes.HousingTargets(axial_mode_hz=96.7, moment_mode_hz=192.0, sag_m=0.13e-3)
# [theta_x, theta_y, x, y, z]: It = 1560.6 kg m^2 and m = 5443 kg as the model file (its It is derived from Table 1)
ROTOR_MASS = np.diag([1560.6, 1560.6, 5443.0, 5443.0, 5443.0])
KP = np.array([2.737e6, 2.737e6, 1.858e6, 1.858e6, 2.599e7])       # |Table 2|


def uncalibrated(p: hsg.HousingParams) -> hsg.HousingParams:
    """The model file's geometry and sections with the calibration knobs at their neutral values."""
    return replace(p, i_beam_stiffness_factor=1.0, solid_stiffness_factor=1.0, added_mass_kg=0.0)


@pytest.fixture(scope="module", params=MODEL_FILES, ids=lambda p: p.stem)
def calibrated(request) -> hsg.HousingParams:
    """A model file's housing, whose knobs are marked fitted by calibrate."""
    return load_model(request.param).housing


@pytest.fixture(scope="module")
def model(calibrated) -> hsg.HousingModel:
    return hsg.build_housing(calibrated)


@pytest.fixture(scope="module")
def reduced(model) -> modes.ReducedHousing:
    return modes.reduce(model, 2000.0)


def ring_rigid_motion(model, theta, translation):
    """Nodal DOFs of a rigid motion (rotation vector `theta`, `translation`) of the bearing octagon only."""
    u = np.zeros(model.n_dof)
    for n in hsg.BEARING_NODES:
        d = model.node_coords_m[n - 1] - model.bearing_centre_m
        u[model.dof(n, "x"):model.dof(n, "x") + 3] = translation + np.cross(theta, d)
    return u


# ----------------------------------------------------------------------------- topology

def test_topology_28_nodes_144_dof_4_grounded(model):
    assert model.node_coords_m.shape == (28, 3)
    assert model.grounded_nodes == (1, 9, 16, 23)
    assert len(model.free_nodes) == 24
    assert model.M.shape == model.K.shape == model.C.shape == (144, 144)
    assert np.allclose(model.node_coords_m[[n - 1 for n in model.grounded_nodes], 2], 0.0)
    used = {n for i, j, _ in model.elements for n in (i, j)}
    assert used == set(range(1, 29))
    assert model.dof_labels[model.dof(6, "z")] == "N6.z"
    assert model.dof(2, "x") == 0 and model.dof(28, "theta_z") == 143


def test_bearing_octagon_nodes_at_table3_angles(model):
    p = model.params
    for k, n in enumerate(hsg.BEARING_NODES):
        x, y, z = model.node_coords_m[n - 1]
        assert math.degrees(math.atan2(y, x)) % 360 == pytest.approx(45.0 * k, abs=1e-9)
        assert math.hypot(x, y) == pytest.approx(p.bearing_radius_m, rel=1e-12)
        assert z == pytest.approx(p.column_height_m - p.hanger_length_m, rel=1e-12)
    assert np.allclose(model.bearing_centre_m[:2], 0.0, atol=1e-12)
    band = [e for e in model.elements if e[2] == "band"]        # 8 chords of the bearing circle, in its plane
    assert len(band) == 8
    for a, b, _ in band:
        pa, pb = model.node_coords_m[a - 1], model.node_coords_m[b - 1]
        assert np.linalg.norm(pa - pb) == pytest.approx(2 * p.bearing_radius_m * math.sin(math.pi / 8), rel=1e-12)
        assert pa[2] == pytest.approx(p.column_height_m - p.hanger_length_m) and pa[2] == pytest.approx(pb[2])


def test_k_and_m_positive_definite(model):
    # (symmetry is not asserted: the assembly symmetrises K and M)
    assert np.linalg.eigvalsh(model.K).min() > 0.0
    assert np.linalg.eigvalsh(model.M).min() > 0.0


def test_bearing_and_added_mass_are_lumped_as_stated(calibrated):
    bare = hsg.build_housing(replace(calibrated, bearing_mass_kg=1.0, added_mass_kg=0.0))
    full = hsg.build_housing(calibrated)
    dm = full.M - bare.M
    for axis in ("x", "y", "z"):
        u = np.zeros(bare.n_dof)
        u[[bare.dof(n, axis) for n in bare.free_nodes]] = 1.0
        assert u @ dm @ u == pytest.approx(calibrated.bearing_mass_kg - 1.0 + calibrated.added_mass_kg, rel=1e-12)
    ring = [bare.dof(n, "z") for n in hsg.BEARING_NODES]
    assert np.diag(dm)[ring] == pytest.approx([(calibrated.bearing_mass_kg - 1.0) / 8] * 8, rel=1e-12)


# ----------------------------------------------------------------------------- damping

def test_rayleigh_ratios_exact_at_60_and_100_hz(model):
    a, b = model.rayleigh
    assert hsg.rayleigh_damping_ratio(a, b, 60.0) == pytest.approx(0.02, rel=1e-12)
    assert hsg.rayleigh_damping_ratio(a, b, 100.0) == pytest.approx(0.01, rel=1e-12)
    w1, w2 = 2 * math.pi * 60.0, 2 * math.pi * 100.0      # zeta = a / (2 w) + b w / 2 by hand
    assert a / (2 * w1) + b * w1 / 2 == pytest.approx(0.02, rel=1e-12)
    assert a / (2 * w2) + b * w2 / 2 == pytest.approx(0.01, rel=1e-12)
    # the damping matrix gives every mode max(Rayleigh ratio, floor), and stays modal (Phi^T C Phi diagonal)
    f, phi = modes.natural_frequencies(model)
    w = 2 * math.pi * f
    cm = phi.T @ model.C @ phi
    assert np.allclose(cm - np.diag(np.diag(cm)), 0, atol=1e-9 * np.abs(cm).max())
    zeta = np.diag(cm) / (2 * w)
    expected = np.maximum(a / (2 * w) + b * w / 2, model.params.damping_floor_zeta)
    assert zeta == pytest.approx(expected, rel=1e-9)
    low = f < 200.0
    assert zeta[low] == pytest.approx(np.maximum(a / (2 * w[low]) + b * w[low] / 2, model.params.damping_floor_zeta), rel=1e-9)
    assert zeta.min() == pytest.approx(model.params.damping_floor_zeta, rel=1e-9)   # passive: C >= 0
    assert np.linalg.eigvalsh(model.C).min() > -1e-9 * np.abs(model.C).max()


def test_papers_damping_data_give_negative_damping_above_205_hz():
    # Eq. (9) with 2 % at 60 Hz and 1 % at 100 Hz: zeta falls faster than 1/w, so b < 0 and
    # zeta(w) = a / (2 w) + b w / 2 crosses zero at w0 = sqrt(-a / b). A hazard to know about.
    a, b = hsg.rayleigh_coefficients(0.02, 60.0, 0.01, 100.0)
    assert a > 0.0 > b
    f0 = math.sqrt(-a / b) / (2 * math.pi)
    assert f0 == pytest.approx(204.94, rel=1e-4)
    assert hsg.rayleigh_damping_ratio(a, b, 1.01 * f0) < 0.0 < hsg.rayleigh_damping_ratio(a, b, 0.99 * f0)


# ----------------------------------------------------------------------------- maps

def test_bearing_map_resultant_equals_generalised_force(model):
    rng = np.random.default_rng(1)
    for _ in range(3):
        f_gen = rng.normal(size=5) * np.array([1e4, 1e4, 1e5, 1e5, 1e5])   # [Mx, My, Fx, Fy, Fz]
        nodal = model.bearing_map.T @ f_gen
        force, moment = np.zeros(3), np.zeros(3)
        for n in model.free_nodes:
            fn = nodal[model.dof(n, "x"):model.dof(n, "x") + 3]
            assert np.all(nodal[model.dof(n, "theta_x"):model.dof(n, "theta_x") + 3] == 0.0)
            force += fn
            moment += np.cross(model.node_coords_m[n - 1] - model.bearing_centre_m, fn)
        scale = np.abs(f_gen).max()
        assert np.allclose(force, f_gen[2:], rtol=0, atol=1e-12 * scale)
        assert np.allclose(moment, [f_gen[0], f_gen[1], 0.0], rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("name", ["bearing_map", "sensor_map"])
def test_maps_return_a_rigid_ring_motion(model, name):
    t = getattr(model, name)
    theta = np.array([2e-4, -3e-4, 5e-4])          # theta_z must not leak into the five coordinates
    trans = np.array([1e-5, -2e-5, 3e-5])
    q = t @ ring_rigid_motion(model, theta, trans)
    assert q == pytest.approx([theta[0], theta[1], *trans], rel=1e-12, abs=1e-18)


def test_tilt_sign_follows_the_right_hand_rule(model):
    r = model.params.bearing_radius_m
    tilt_x = ring_rigid_motion(model, np.array([1e-4, 0.0, 0.0]), np.zeros(3))
    tilt_y = ring_rigid_motion(model, np.array([0.0, 1e-4, 0.0]), np.zeros(3))
    assert tilt_x[model.dof(8, "z")] == pytest.approx(r * 1e-4, rel=1e-12)    # +theta_x lifts +y
    assert tilt_y[model.dof(6, "z")] == pytest.approx(-r * 1e-4, rel=1e-12)   # +theta_y lowers +x
    for t in (model.sensor_map, model.bearing_map):
        assert (t @ tilt_x)[0] == pytest.approx(1e-4, rel=1e-12)
        assert (t @ tilt_y)[1] == pytest.approx(1e-4, rel=1e-12)
    # Table 3: theta_x from the z probes at N8, N22; theta_y from N15, N6.
    u = np.zeros(model.n_dof)
    u[model.dof(8, "z")], u[model.dof(22, "z")] = r * 1e-4, -r * 1e-4
    u[model.dof(6, "z")], u[model.dof(15, "z")] = -r * 2e-4, r * 2e-4
    assert (model.sensor_map @ u)[:2] == pytest.approx([1e-4, 2e-4], rel=1e-12)


def test_sensor_map_uses_table3_nodes_only(model):
    s = model.sensor_map
    used = {int(model.dof_labels[j].split(".")[0][1:]) for j in np.flatnonzero(np.any(s != 0, axis=0))}
    assert used == {6, 8, 15, 22}


# ----------------------------------------------------------------------------- calibration (Table 4, Sec. 5.1)

def test_calibrated_model_hits_table4_and_sag(model):
    c = modes.classify_modes(model)
    # the files hold the fit's optimum to full precision, so the targets hold far tighter than calibrate's 0.5 %
    assert c["axial_hz"] == pytest.approx(TARGETS.axial_mode_hz, rel=1e-6)
    assert c["moment_hz"] == pytest.approx(TARGETS.moment_mode_hz, rel=1e-6)
    assert modes.static_sag(model, WEIGHT_N) == pytest.approx(TARGETS.sag_m, rel=1e-6)
    assert len(c["all"]) == 144


def test_identified_modes_move_the_bearing_as_named(model):
    c = modes.classify_modes(model)
    _, phi = modes.natural_frequencies(model)
    u = modes.bearing_motion(model, phi)
    ax, mo = u[:, c["axial_index"]], u[:, c["moment_index"]]
    assert ax[4] ** 2 > 0.95 * ax @ ax
    assert ax[0] ** 2 + ax[1] ** 2 + ax[2] ** 2 + ax[3] ** 2 < 0.05 * ax @ ax
    assert mo[0] ** 2 + mo[1] ** 2 > 0.8 * mo @ mo


def test_sag_is_the_compliance_times_the_load(model):
    t = model.bearing_map
    u = np.linalg.solve(model.K, t.T @ np.array([0, 0, 0, 0, -WEIGHT_N]))
    z_mean = np.mean([u[model.dof(n, "z")] for n in hsg.BEARING_NODES])
    assert modes.static_sag(model, WEIGHT_N) == pytest.approx(-z_mean, rel=1e-12)
    assert modes.static_sag(model, 2 * WEIGHT_N) == pytest.approx(2 * modes.static_sag(model, WEIGHT_N), rel=1e-12)


@pytest.mark.parametrize("path", MODEL_FILES, ids=lambda p: p.stem)
def test_the_files_calibration_targets_are_the_papers(path):
    m = load_model(path)
    assert m.housing_targets == TARGETS and m.rotor.mass_kg == 5443.0      # the load: Table 1's mass


def test_the_files_fitted_knobs_are_what_calibrate_finds_from_factors_1(calibrated):
    """The model files' fitted knobs are calibrate's result started from factors 1 (the near-1 fit is not unique:
    from factors 10 it ends elsewhere, as its file says; the default's ends at the same knobs)."""
    fit = modes.calibrate(uncalibrated(calibrated), TARGETS, WEIGHT_N)
    for knob in ("i_beam_stiffness_factor", "solid_stiffness_factor", "added_mass_kg"):
        assert getattr(fit, knob) == pytest.approx(getattr(calibrated, knob), rel=1e-6), knob


def test_uncalibrated_model_misses_the_targets(calibrated):
    """Without the knobs the targets are missed (near-1 sections: axial -5 %, moment -6 %, sag +16 %; the default's:
    -46 %, -59 %, +284 %), so the knobs carry the fit and the tests above mean something."""
    m = hsg.build_housing(uncalibrated(calibrated))
    c = modes.classify_modes(m)
    miss = np.array([c["axial_hz"] / TARGETS.axial_mode_hz, c["moment_hz"] / TARGETS.moment_mode_hz,
                     modes.static_sag(m, WEIGHT_N) / TARGETS.sag_m]) - 1
    assert np.max(np.abs(miss)) > 0.05


# ----------------------------------------------------------------------------- reduction

def test_reduced_model_is_orthonormal_and_keeps_the_low_modes(model, reduced):
    n = reduced.n
    assert reduced.basis.shape == (144, n)
    assert np.allclose(reduced.basis.T @ model.M @ reduced.basis, np.eye(n), atol=1e-9)
    kr = reduced.basis.T @ model.K @ reduced.basis
    assert np.allclose(kr, reduced.K_r, rtol=0, atol=1e-9 * np.abs(kr).max())
    w_r = np.sqrt(np.diag(reduced.K_r))
    # Each coordinate's damping is Eq. (9)'s Rayleigh ratio zeta(w) = a / (2 w) + b w / 2 through the model
    # file's two points, floored: a and b solved here, not by the code under test.
    p = model.params
    w1, w2 = 2 * np.pi * p.damping_f1_hz, 2 * np.pi * p.damping_f2_hz
    a, b = np.linalg.solve([[1 / (2 * w1), w1 / 2], [1 / (2 * w2), w2 / 2]], [p.damping_zeta_1, p.damping_zeta_2])
    zeta_ref = np.maximum(a / (2 * w_r) + b * w_r / 2, p.damping_floor_zeta)
    np.testing.assert_allclose(np.diag(reduced.C_r), 2 * zeta_ref * w_r, rtol=1e-9, atol=0)
    kept_c = reduced.basis[:, :reduced.n_modes_kept].T @ model.C @ reduced.basis[:, :reduced.n_modes_kept]
    assert np.allclose(kept_c, reduced.C_r[:reduced.n_modes_kept, :reduced.n_modes_kept],
                       atol=1e-8 * np.abs(kept_c).max())     # the kept modes' damping is the full model's
    f_full, _ = modes.natural_frequencies(model)
    kept = f_full[f_full < reduced.cutoff_hz]
    assert reduced.n_modes_kept == len(kept) and n == len(kept) + 5
    assert reduced.frequencies_hz[:len(kept)] == pytest.approx(kept, rel=1e-9)
    assert np.allclose(reduced.bearing_map_r, model.bearing_map @ reduced.basis)
    assert np.allclose(reduced.sensor_map_r, model.sensor_map @ reduced.basis)


@pytest.mark.parametrize("cutoff_hz", [300.0, 2000.0])
def test_reduced_model_keeps_the_static_bearing_compliance(model, cutoff_hz):
    red = modes.reduce(model, cutoff_hz)
    full = modes.bearing_compliance(model)
    comp = red.bearing_map_r @ np.diag(1.0 / np.diag(red.K_r)) @ red.bearing_map_r.T
    assert np.allclose(comp, full, rtol=0, atol=1e-9 * np.abs(full).max())
    if cutoff_hz < 1000.0:
        # Modal truncation alone (no static correction) misses it: the check has teeth.
        k = red.n_modes_kept
        trunc = red.bearing_map_r[:, :k] @ np.diag(1.0 / np.diag(red.K_r)[:k]) @ red.bearing_map_r[:, :k].T
        assert abs(trunc[4, 4] / full[4, 4] - 1) > 1e-3


def coupled_eigenvalues(m_h, k_h, t, kp):
    """Undamped housing + rigid rotor coupled by f = Kp (T q - q_f) (Eq. 5; -f on the housing, Eq. 7)."""
    kd = np.diag(kp)
    m = sla.block_diag(m_h, ROTOR_MASS)
    k = np.block([[k_h + t.T @ kd @ t, -t.T @ kd], [-kd @ t, kd]])
    return sla.eigh(k, m, eigvals_only=True)


@pytest.mark.parametrize("sign", [+1.0, -1.0])
def test_reduced_and_full_coupled_systems_agree_below_1khz(model, reduced, sign):
    lam_full = coupled_eigenvalues(model.M, model.K, model.bearing_map, sign * KP)
    lam_red = coupled_eigenvalues(reduced.M_r, reduced.K_r, reduced.bearing_map_r, sign * KP)
    limit = (2 * math.pi * 1000.0) ** 2
    low_full = lam_full[np.abs(lam_full) < limit]
    low_red = lam_red[np.abs(lam_red) < limit]
    assert len(low_full) == len(low_red) > 10
    if sign < 0:
        assert np.sum(low_full < 0) == 5        # Table 2's negative stiffness: five unstable real pairs
    # Modal truncation without the static correction is off by about 1.3e-5 here; with it, 1e-11.
    f_full, f_red = np.sqrt(np.abs(low_full)), np.sqrt(np.abs(low_red))
    assert f_red == pytest.approx(f_full, rel=5e-7)
    assert low_red == pytest.approx(low_full, rel=1e-6)


# ----------------------------------------------------------------------------- validation

@pytest.mark.parametrize("field, value", [("youngs_modulus_pa", 0.0), ("column_height_m", -1.0),
                                          ("bearing_mass_kg", math.nan), ("added_mass_kg", -1.0),
                                          ("damping_zeta_1", math.inf), ("i_beam_stiffness_factor", 0.0)])
def test_params_reject_non_physical_values(field, value):
    with pytest.raises(ValueError, match=field):
        replace(load_model(DEFAULT_MODEL).housing, **{field: value})


def test_rayleigh_coefficients_reject_equal_frequencies():
    with pytest.raises(ValueError, match="f1_hz"):
        hsg.rayleigh_coefficients(0.02, 60.0, 0.01, 60.0)


def test_the_near1_file_differs_from_the_default_only_in_its_housing():
    """models/shfes-100kwh-near1.toml is the default model with other housing sections: every other table equal,
    so an assumption changed in the default cannot silently stay behind in near-1."""
    from shfes_opt.inputs.params import read_toml
    default, near1 = (read_toml(p)[0] for p in MODEL_FILES)
    assert set(default) == set(near1)
    for table in set(default) - {"model", "housing"}:
        assert near1[table] == default[table], table


#: AISC Steel Construction Manual Table 1-1 figures of the rolled sections the model files name [in^2, in^4]
AISC = {"W310x39": {"area_m2": 7.65, "iy_m4": 17.3, "iz_m4": 204.0, "torsion_j_m4": 0.300},
        "W14x193": {"area_m2": 56.8, "iy_m4": 931.0, "iz_m4": 2400.0, "torsion_j_m4": 34.8},
        "W16x31": {"area_m2": 9.13, "iy_m4": 12.4, "iz_m4": 375.0, "torsion_j_m4": 0.461}}
#: The plate strips the files' sources describe: (thickness, width) [m]; None: the wall's arc 2 pi r / 8
STRIPS = {"shfes-100kwh": {"flange": (0.015, 0.25), "wall": (0.015, 0.25), "band": (0.015, 0.25)},
          "shfes-100kwh-near1": {"flange": (0.018, 0.25), "wall": (0.018, None), "band": (0.018, 0.25)}}
INCH = 0.0254


@pytest.mark.parametrize("path", MODEL_FILES, ids=lambda p: p.stem)
def test_member_sections_are_their_stated_sources(path):
    """Every member group's numbers are what their sources say: the rolled sections their AISC figures (area
    in^2, inertias in^4), the plate strips frame.rectangular_section of their thickness and width (the near-1
    hangers' width the wall's arc per hanger, from bearing_radius_m)."""
    import re

    from shfes_opt.components.frame import rectangular_section
    from shfes_opt.inputs.params import read_toml
    h = read_toml(path)[0]["housing"]
    for group in ("column", "beam"):
        name = re.search(r"W\d+x\d+", h[group]["area_m2"]["source"]).group(0)
        for key, inches in AISC[name].items():
            assert h[group][key]["value"] == pytest.approx(inches * INCH ** (2 if key == "area_m2" else 4),
                                                           rel=2e-3), (group, key)
    for group, (t, w) in STRIPS[path.stem].items():
        width = 2 * math.pi * h["bearing_radius_m"]["value"] / 8 if w is None else w
        ref = rectangular_section(t, width)
        assert f"{t * 1e3:.0f} mm" in h[group]["area_m2"]["source"], group
        for key in ("area_m2", "iy_m4", "iz_m4", "torsion_j_m4"):
            if key in h[group]:
                assert h[group][key]["value"] == pytest.approx(getattr(ref, key), rel=1e-9), (group, key)
