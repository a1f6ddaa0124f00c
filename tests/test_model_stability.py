"""Linear stability of the drill-string model: roots, limits, D-subdivision, charts, CLI."""

from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from rig.cli import main
from rig.config.model import load_model
from sim.model.dsub import boundary_curves, torsional_limit, uniform_lobe
from sim.model.stability import (
    LinearModel,
    characteristic_function,
    chart_rows,
    linear_dde_matrices,
    relative_residual,
    rightmost_roots,
    spectral_abscissa,
    stability_chart,
)

SEED_POINTS = [(7.336, 0.6417), (9.170, 1.401), (2.934, 1.099)]
NON_UNIFORM_DEG = [80.0, 100.0, 85.0, 95.0]


@pytest.fixture(scope="module")
def table1():
    """The dimensionless Table 1 model (4 uniform blades)."""
    return load_model().dimensionless()


@pytest.fixture(scope="module")
def non_uniform(table1):
    return table1.with_blades(NON_UNIFORM_DEG)


def seed_characteristic(p, omega0, v, lam):
    """The seed's characteristic equation for n uniform blades, written out independently."""
    n = len(p.blade_angles_rad)
    e = 1.0 - np.exp(-2.0 * math.pi * lam / (n * omega0))
    axial = lam**2 + 2 * p.zeta * p.beta * lam + p.beta**2
    torsional = lam**2 + 2 * p.kappa * lam + 1.0
    return axial * torsional - n * v * e * axial + n * p.psi * e * torsional


def system_determinant(p, omega0, v, lam):
    """det(l I - A0 - sum_i A_i exp(-l tau_i)) of the first-order DDE system."""
    a0, delayed = linear_dde_matrices(p, omega0, v)
    m = lam * np.eye(4) - a0
    for tau, a in delayed:
        m = m - a * np.exp(-lam * tau)
    return np.linalg.det(m)


# ----------------------------------------------------------------------------------- roots
@pytest.mark.parametrize("omega0,v", SEED_POINTS + [(1.0, 1.5), (5.2, 0.3)])
def test_characteristic_function_vanishes_at_returned_roots(table1, omega0, v):
    roots = rightmost_roots(table1, omega0, v, n_roots=6)
    assert len(roots) == 6
    reals = [r.re for r in roots]
    assert reals == sorted(reals, reverse=True)
    for r in roots:
        lam = r.value
        assert r.residual < 1e-12
        scale = abs(lam) ** 4 + table1.psi * abs(lam) ** 2 * 8 + 1.0
        assert abs(characteristic_function(table1, omega0, v, lam)) / scale < 1e-12
        assert abs(seed_characteristic(table1, omega0, v, lam)) / scale < 1e-12
        assert abs(system_determinant(table1, omega0, v, lam)) / scale < 1e-11
        # conjugate symmetry: the conjugate is a root too
        assert relative_residual(table1, omega0, v, np.conj(lam)) < 1e-12


def test_non_uniform_roots_are_roots_of_the_multi_delay_system(non_uniform):
    for omega0, v in SEED_POINTS:
        for r in rightmost_roots(non_uniform, omega0, v, n_roots=6):
            scale = abs(r.value) ** 4 + 1.0
            assert abs(system_determinant(non_uniform, omega0, v, r.value)) / scale < 1e-11
            # and not of the uniform model's equation (the delays do matter)
        top = rightmost_roots(non_uniform, omega0, v, n_roots=1)[0].value
        assert abs(seed_characteristic(non_uniform, omega0, v, top)) > 1e-6


def test_seed_points_stability(table1):
    """Point 1 of the seed's Fig. 3 is stable, points 2 and 3 unstable (regression values)."""
    a = [spectral_abscissa(table1, w, v) for w, v in SEED_POINTS]
    assert a[0] == pytest.approx(-0.00461247, abs=1e-7)
    assert a[1] == pytest.approx(0.00825036, abs=1e-7)
    assert a[2] == pytest.approx(1.38201795, abs=1e-7)


def test_equal_angles_give_the_uniform_result_exactly(table1):
    for n in (4, 5, 7):
        uniform = table1.with_blades(n)
        equal = table1.with_blades([360.0 / n] * n)
        for omega0, v in SEED_POINTS:
            ru = rightmost_roots(uniform, omega0, v, n_roots=6, nodes=20)
            re = rightmost_roots(equal, omega0, v, n_roots=6, nodes=20)
            assert [r.value for r in ru] == [r.value for r in re]
            assert [r.residual for r in ru] == [r.residual for r in re]
        grid = np.linspace(2.0, 10.0, 7)
        rows = np.linspace(0.2, 1.6, 5)
        assert np.array_equal(chart_rows(LinearModel.from_params(uniform), grid, rows)[0],
                              chart_rows(LinearModel.from_params(equal), grid, rows)[0])


def test_nearly_equal_angles_are_close_to_uniform(table1):
    eps = 1e-4
    nearly = table1.with_blades([90.0 + eps, 90.0 - eps, 90.0 + eps, 90.0 - eps])
    for omega0, v in SEED_POINTS:
        a = rightmost_roots(table1, omega0, v, n_roots=4)
        b = rightmost_roots(nearly, omega0, v, n_roots=4)
        for x, y in zip(a, b):
            assert abs(x.value - y.value) < 1e-5
            assert x.value != y.value


def test_no_delay_coupling_gives_two_damped_oscillators(table1):
    """psi = v = 0: the roots of l^2 + 2 zeta beta l + beta^2 and l^2 + 2 kappa l + 1."""
    p = LinearModel(beta=1.58, psi=0.0, zeta=0.05, kappa=0.02,
                    blade_angles_rad=tuple(math.radians(a) for a in NON_UNIFORM_DEG))
    b, z, k = p.beta, p.zeta, p.kappa
    expected = sorted([complex(-z * b, s * b * math.sqrt(1 - z * z)) for s in (1, -1)]
                      + [complex(-k, s * math.sqrt(1 - k * k)) for s in (1, -1)],
                      key=lambda c: (-c.real, -c.imag))
    got = [r.value for r in rightmost_roots(p, 3.0, 0.0, n_roots=4)]
    for g, e in zip(got, expected):
        assert abs(g - e) < 1e-13


def test_fast_rotation_limit_and_first_order_shift(table1):
    """omega0 -> infinity: S(l) ~ 2 pi l / omega0, the roots tend to the oscillators' roots.

    First order: axial roots shift by -(2 pi l / omega0) psi / A'(l), torsional ones by
    +(2 pi l / omega0) v / B'(l).
    """
    p = table1
    v = 0.8
    b, z, k = p.beta, p.zeta, p.kappa
    axial = complex(-z * b, b * math.sqrt(1 - z * z))
    torsional = complex(-k, math.sqrt(1 - k * k))
    for omega0 in (1e4, 1e5):  # second order is O(psi 2 pi / omega0) relative
        roots = [r.value for r in rightmost_roots(p, omega0, v, n_roots=8) if r.im > 0]
        shift_a = -(2 * math.pi * axial / omega0) * p.psi / (2 * axial + 2 * z * b)
        shift_t = (2 * math.pi * torsional / omega0) * v / (2 * torsional + 2 * k)
        for base, shift in ((axial, shift_a), (torsional, shift_t)):
            nearest = min(roots, key=lambda r: abs(r - base))
            assert abs(nearest - base) < 100.0 / omega0
            assert abs((nearest - base) - shift) < 0.02 * abs(shift)


def test_convergence_in_nodes(table1):
    """Collocation eigenvalues converge to the polished roots as the nodes grow."""
    for omega0, v in [(2.934, 1.099), (1.0, 1.5), (0.6, 0.5)]:
        reference = rightmost_roots(table1, omega0, v, n_roots=4, nodes=80)
        errors = []
        for nodes in (6, 12, 24, 48):
            roots = rightmost_roots(table1, omega0, v, n_roots=4, nodes=nodes)
            errors.append(max(abs(r.collocation_value - r.value) for r in roots))
            if nodes >= 24:
                for r, ref in zip(roots, reference):
                    assert abs(r.value - ref.value) < 1e-10
        assert errors[-1] < 1e-9
        assert errors[-1] < errors[1] < errors[0] or errors[0] < 1e-9


def test_bad_points_raise_config_error(table1):
    from sim.errors import ConfigError

    with pytest.raises(ConfigError, match="omega0"):
        rightmost_roots(table1, 0.0, 1.0)
    with pytest.raises(ConfigError, match="nodes"):
        rightmost_roots(table1, 1.0, 1.0, nodes=1)
    with pytest.raises(ConfigError, match="omega0"):
        stability_chart(table1, [-1.0, 2.0], [0.5], workers=1)


# --------------------------------------------------------------------------- D-subdivision
@pytest.mark.parametrize("blades", [None, NON_UNIFORM_DEG, [60.0, 80.0, 70.0, 75.0, 75.0]])
def test_d_subdivision_points_have_a_root_on_the_imaginary_axis(table1, blades):
    p = table1 if blades is None else table1.with_blades(blades)
    curves = boundary_curves(p, (0.5, 12.0), (0.0, 2.0))
    assert curves
    omega = np.concatenate([c.omega for c in curves])
    omega0 = np.concatenate([c.omega0 for c in curves])
    v = np.concatenate([c.v for c in curves])
    assert np.max(relative_residual(p, omega0, v, 1j * omega)) < 1e-9
    # independently, the collocation finds a root i omega there
    fast = np.nonzero(omega0 > 1.5)[0]  # slower: many roots right of the axis
    picks = np.random.default_rng(1).choice(fast, size=6, replace=False)
    for k in picks:
        roots = rightmost_roots(p, float(omega0[k]), float(v[k]), n_roots=16)
        nearest = min(roots, key=lambda r: abs(r.value - 1j * omega[k]))
        assert abs(nearest.value - 1j * omega[k]) < 1e-7


def test_d_subdivision_crosses_the_chart_boundary(table1):
    """Along v = 0.5 the abscissa changes sign exactly where a curve crosses."""
    curves = boundary_curves(table1, (4.0, 7.0), (0.0, 1.0))
    crossings = []
    for c in curves:
        s = np.sign(c.v - 0.5)
        for i in np.nonzero(s[:-1] != s[1:])[0]:
            t = (0.5 - c.v[i]) / (c.v[i + 1] - c.v[i])
            crossings.append(c.omega0[i] + t * (c.omega0[i + 1] - c.omega0[i]))
    crossings = [w for w in crossings if 4.0 < w < 7.0]
    assert len(crossings) == 1
    w = crossings[0]
    assert spectral_abscissa(table1, w - 1e-3, 0.5) > 0 > spectral_abscissa(table1, w + 1e-3, 0.5)


def test_uniform_lobes_closed_form(table1):
    curves = boundary_curves(table1, (0.5, 12.0), (0.0, 2.0))
    pts = np.concatenate([np.c_[c.omega0, c.v] for c in curves])
    omega = np.linspace(0.86, 0.96, 9)
    omega0, v = uniform_lobe(table1, 0, omega)
    assert np.max(relative_residual(table1, omega0, v, 1j * omega)) < 1e-12
    for w0, vv in zip(omega0, v):
        if 0.5 < w0 < 12 and 0 < vv < 2:
            d = np.min(np.hypot((pts[:, 0] - w0) / 11.5, (pts[:, 1] - vv) / 2.0))
            assert d < 5e-3
    with pytest.raises(ValueError):
        uniform_lobe(table1.with_blades(NON_UNIFORM_DEG), 0, omega)


STRONGLY_UNEVEN_DEG = [50.0, 95.0, 60.0, 85.0, 70.0]


@pytest.mark.parametrize("omega0", [1.0, 2.934, 7.336, 12.0])
def test_torsional_limit_is_where_the_torsional_pair_crosses(table1, omega0):
    for p in (table1.with_blades(5), table1.with_blades(STRONGLY_UNEVEN_DEG)):
        w, v_c = torsional_limit(p, omega0)
        assert 0.5 < w < 1.5 and v_c > 0
        if p.is_uniform:  # the seed's characteristic equation, written out independently
            f = seed_characteristic(p, omega0, v_c, 1j * w)
            assert abs(f) < 1e-10 * (1 + abs(p.psi))
        # collocation: the pair near i w is stable just below v_c and unstable just above
        def pair(v, w=w, p=p):
            roots = rightmost_roots(p, omega0, v, n_roots=16)
            return min(roots, key=lambda r: abs(r.value - 1j * w))
        below, at, above = pair(v_c * (1 - 1e-3)), pair(v_c), pair(v_c * (1 + 1e-3))
        assert abs(at.value - 1j * w) < 1e-7
        assert below.re < 0 < above.re


def test_uneven_spacing_barely_moves_the_torsional_limit(table1):
    """The model's prediction (docs/regenerative-study.md): a strongly uneven bit moves the
    torsional limit by about 0.1 %, while it moves the rightmost root of an axial-lobe point
    by tens of per cent."""
    uniform, uneven = table1.with_blades(5), table1.with_blades(STRONGLY_UNEVEN_DEG)
    for omega0 in (2.934, 7.336, 12.0):
        shift = torsional_limit(uneven, omega0)[1] / torsional_limit(uniform, omega0)[1] - 1
        assert 0 < shift < 2e-3
    a_u = spectral_abscissa(uniform, 2.934, 1.099)
    a_s = spectral_abscissa(uneven, 2.934, 1.099)
    assert a_s > 0 and abs(a_s / a_u - 1) > 0.1


def test_torsional_limit_bad_input(table1):
    with pytest.raises(ValueError, match="omega0"):
        torsional_limit(table1, 0.0)
    with pytest.raises(ValueError, match="no boundary point"):
        torsional_limit(table1, 7.0, band=(3.0, 3.5))


# ---------------------------------------------------------------------------------- charts
def test_chart_agrees_with_pointwise_roots(table1, non_uniform):
    omega0 = np.linspace(1.0, 11.0, 13)
    v = np.linspace(0.05, 1.95, 11)
    for p in (table1, non_uniform):
        chart = stability_chart(p, omega0, v, workers=1)
        assert chart.abscissa.shape == (v.size, omega0.size)
        pointwise = np.array([[spectral_abscissa(p, w, vv) for w in omega0] for vv in v])
        assert np.array_equal(chart.stable, pointwise < 0)
        assert np.max(np.abs(chart.abscissa - pointwise)) < 1e-9
        assert 0 < chart.stable.mean() < 1


def test_chart_takes_any_executor(table1):
    omega0 = np.linspace(2.0, 11.0, 10)
    v = np.linspace(0.1, 1.9, 9)
    serial = stability_chart(table1, omega0, v, workers=1)
    with ThreadPoolExecutor(max_workers=2) as pool:
        threaded = stability_chart(table1, omega0, v, executor=pool, rows_per_task=2)
    processes = stability_chart(table1, omega0, v, workers=2)
    for other in (threaded, processes):
        assert np.array_equal(other.stable, serial.stable)
        assert np.max(np.abs(other.abscissa - serial.abscissa)) < 1e-9
    seen: list[tuple[int, int]] = []
    stability_chart(table1, omega0, v, workers=1, rows_per_task=4,
                    progress=lambda done, total: seen.append((done, total)))
    assert seen[-1] == (v.size, v.size)


# ------------------------------------------------------------------------------------- CLI
def test_cli_roots_json(capsys):
    assert main(["stability", "roots", "--omega0", "7.336", "--v", "0.6417", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["omega0"] == 7.336 and out["v"] == 0.6417
    assert out["stable"] is True
    assert len(out["roots"]) >= 6
    assert all(set(r) >= {"re", "im", "residual"} for r in out["roots"])
    reals = [r["re"] for r in out["roots"]]
    assert reals == sorted(reals, reverse=True)
    op = out["operating_point"]
    assert set(op) >= {"rpm", "wob_kN", "rop_m_per_h", "depth_of_cut_mm_per_rev"}
    assert op["rpm"] == pytest.approx(200.0, rel=2e-3)  # Fig. 3 point 1 is 200 rpm


def test_cli_roots_table_and_blades(capsys):
    assert main(["stability", "roots", "--omega0", "2.934", "--v", "1.099",
                 "--blades-deg", "80,100,85,95", "--nodes", "40"]) == 0
    text = capsys.readouterr().out
    assert "UNSTABLE" in text and "residual" in text


def test_cli_chart_json_png_csv(tmp_path, capsys):
    png, csv = tmp_path / "chart.png", tmp_path / "chart.csv"
    assert main(["stability", "chart", "--omega0", "2:10:9", "--v", "0.2:1.8:5",
                 "--workers", "1", "--blades-deg", "80,100,85,95", "--overlay-uniform",
                 "--out", str(png), "--csv", str(csv), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["omega0"]) == 9 and len(out["v"]) == 5
    assert np.asarray(out["abscissa"]).shape == (5, 9)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = csv.read_text().splitlines()
    assert lines[0] == "omega0,v,abscissa,stable" and len(lines) == 1 + 45


@pytest.mark.parametrize("argv", [
    ["stability", "chart", "--omega0", "0:10:5"],
    ["stability", "chart", "--v", "1:0:5"],
    ["stability", "chart", "--v", "0:1"],
    ["stability", "chart", "--workers", "0"],
    ["stability", "chart", "--overlay-uniform"],
    ["stability", "roots", "--omega0", "-1", "--v", "1"],
    ["stability", "roots", "--omega0", "1", "--v", "1", "--blades-deg", "90,90"],
    ["stability", "roots", "--omega0", "1", "--v", "1", "--model", "/nonexistent.yaml"],
])
def test_cli_bad_input_is_one_line_exit_2(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error" in err
