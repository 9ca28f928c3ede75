"""The bundled vessel types (common/plant/vessel_types.py), the Hull's validation
(common/plant/hull.py) and Clarke, Gedling and Hine's linear model (common/plant/clarke83.py)."""

import dataclasses
import math

import numpy as np
import pytest

from flotilla.common.plant.clarke83 import clarke83, clarke83_problems
from flotilla.common.plant.hull import Hull, hull_problems, nominal, top_speed
from flotilla.common.plant.model import PAPER_PARAMS, VesselParams
from flotilla.common.plant.vessel_types import CYBERSHIP2, PAPER, USV2M, VESSEL_TYPES


@pytest.mark.parametrize("name", sorted(VESSEL_TYPES))
def test_every_bundled_type_is_valid(name: str) -> None:
    h = VESSEL_TYPES[name]
    assert h.name == name
    assert hull_problems(h) == []
    assert top_speed(h) > 0.0
    assert h.cruise_speed_m_s <= top_speed(h)


def test_the_catalogue_is_read_only() -> None:
    with pytest.raises(TypeError):
        VESSEL_TYPES["x"] = PAPER  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        PAPER.m11 = 2.0  # type: ignore[misc]


def test_paper_is_eq_1() -> None:
    assert nominal(PAPER) == PAPER_PARAMS
    assert (PAPER.m23, PAPER.d23, PAPER.d32) == (0.0, 0.0, 0.0)
    assert PAPER.surge_force_max_n == pytest.approx(5.0 * 1.612)
    assert PAPER.yaw_moment_max_nm == pytest.approx(2.0 * 1.035)
    assert top_speed(PAPER) == pytest.approx(5.0 * 1.612 / 1.436)  # 5.613 m/s
    assert PAPER.passive


def test_cybership2_numbers() -> None:
    h = CYBERSHIP2
    assert (h.m11, h.m22, h.m33) == pytest.approx((25.8, 33.8, 2.76))
    assert h.m23 == pytest.approx(23.8 * 0.046)  # 1.0948
    assert nominal(h) == pytest.approx(VesselParams(25.8, 33.8, 2.76, 0.72253, 0.88965, 1.9))
    assert (h.d23, h.d32) == (7.25, -0.0313)
    assert (h.surge_force_max_n, h.yaw_moment_max_nm) == (2.0, 1.5)
    u = top_speed(h)
    assert 0.72253 * u + 1.32742 * u * u + 5.86643 * u**3 == pytest.approx(2.0, rel=1e-12)
    assert u == pytest.approx(0.5787, abs=1e-4)
    assert not h.passive
    # stable at rest all the same: M^-1 D_L has eigenvalues with positive real parts
    m = np.array([[h.m11, 0, 0], [0, h.m22, h.m23], [0, h.m23, h.m33]])
    d = np.array([[h.d11, 0, 0], [0, h.d22, h.d23], [0, h.d32, h.d33]])
    assert np.linalg.eigvals(np.linalg.solve(m, d)).real.min() > 0.0
    assert np.linalg.eigvalsh(d + d.T).min() < 0.0


def test_usv2m_numbers() -> None:
    h = USV2M
    assert h.m11 == pytest.approx(85.5)
    assert h.m22 == pytest.approx(162.5)
    assert h.m23 == pytest.approx(12.25)
    assert h.m33 == pytest.approx(42.651, abs=1e-3)
    assert h.d22 == pytest.approx(h.m22)  # sway time constant 1 s
    assert h.d33 == pytest.approx(h.m33)  # yaw time constant 1 s
    assert h.surge_force_max_n == pytest.approx(24.4 * 9.81)  # 2 x 119.7 N
    assert h.yaw_moment_max_nm == pytest.approx(2 * 0.395 * 0.5 * 13.6 * 9.81)  # 52.7 N m
    assert top_speed(h) == pytest.approx(6 * 0.5144)  # 6 knots
    assert h.cruise_speed_m_s == pytest.approx(120.0 / h.d11)
    assert h.passive


def test_clarke83_cannot_model_the_catamaran() -> None:
    """Clarke's monohull regressions at the Otter's L = 2, B = 1.08, T = 0.195, C_b = 0.185:
    the total yaw inertia comes out negative, which is why usv2m takes otter.py's numbers."""
    draft = 80.0 / (1025.0 * 2 * 0.4 * 0.25 * 2.0)
    cb = 80.0 / (1025.0 * 2.0 * 1.08 * draft)
    c = clarke83(2.0, 1.08, draft, cb, 1.5, 0.0, 0.5, surge_time_constant_s=2.0)
    assert c.mass_kg == pytest.approx(80.0)
    assert c.m33 < 0.0
    assert c.m22 < c.mass_kg  # negative sway added mass
    assert any(p.startswith("m33") for p in clarke83_problems(c))


def test_clarke83_against_the_prime_system_in_matrices() -> None:
    """A 50 m ship (Fossen's shipClarke83 example: L = 50, B = 7, T = 5, C_b = 0.7, U = 3,
    r_z = 0.25 L, x_g = 1 here), its derivatives made dimensional by the transformation
    M = 1/2 rho L^3 T^-1 M' T^-1 with T^-1 = diag(1, 1, L) (Fossen 2021, Appendix D)."""
    el, b, t, cb, u, xg, rz, ts = 50.0, 7.0, 5.0, 0.7, 3.0, 1.0, 12.5, 50.0
    rho = 1025.0
    c = clarke83(el, b, t, cb, u, xg, rz, surge_time_constant_s=ts)
    assert clarke83_problems(c) == []
    m = rho * cb * el * b * t
    iz = m * (rz**2 + xg**2)
    s = math.pi * (t / el) ** 2
    bl, bt = b / el, b / t
    ma_prime = -s * np.array(
        [
            [0.0, 0.0, 0.0],
            [0.0, 1 + 0.16 * cb * bt - 5.1 * bl**2, 0.67 * bl - 0.0033 * bt**2],
            [0.0, 1.1 * bl - 0.041 * bt, 1 / 12 + 0.017 * cb * bt - 0.33 * bl],
        ]
    )
    n_prime = -s * np.array(
        [
            [0.0, 0.0, 0.0],
            [0.0, 1 + 0.4 * cb * b / t, -0.5 + 2.2 * b / el - 0.08 * b / t],
            [0.0, 0.5 + 2.4 * t / el, 0.25 + 0.039 * b / t - 0.56 * b / el],
        ]
    )
    tinv = np.diag([1.0, 1.0, el])
    m_a = -(0.5 * rho * el**3) * tinv @ ma_prime @ tinv
    m_a[0, 0] = 0.1 * m
    d = -(0.5 * rho * el**2 * u) * tinv @ n_prime @ tinv
    d[0, 0] = 1.1 * m / ts
    m_rb = np.array([[m, 0, 0], [0, m, m * xg], [0, m * xg, iz]])
    total = m_rb + m_a
    got_m = np.array([[c.m11, 0, 0], [0, c.m22, c.m23], [0, c.m32, c.m33]])
    got_d = np.array([[c.d11, 0, 0], [0, c.d22, c.d23], [0, c.d32, c.d33]])
    np.testing.assert_allclose(got_m, total, rtol=1e-12)
    np.testing.assert_allclose(got_d, d, rtol=1e-12)
    assert c.iz_kgm2 == pytest.approx(iz)


def test_clarke83_refuses_nonsense() -> None:
    with pytest.raises(ValueError, match="cruise_speed"):
        clarke83(50.0, 7.0, 5.0, 0.7, 0.0, 0.0, 12.5, surge_time_constant_s=50.0)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"m11": -1.0}, "m11"),
        ({"m22": 0.0}, "m22"),
        ({"d33": -0.1}, "d33"),
        ({"m23": 10.0}, "m23"),  # m22 m33 - m23^2 = 33.8 x 2.76 - 100 < 0
        ({"length_m": 0.0}, "length_m"),
        ({"surge_force_max_n": -2.0}, "surge_force_max_n"),
        ({"yaw_moment_max_nm": 0.0}, "yaw_moment_max_nm"),
        ({"lateral_area_m2": -0.1}, "lateral_area_m2"),
        ({"x_uu": 1.0}, "x_uu"),
        ({"d23": 100.0, "d32": 1.0}, "d23"),  # det D_L < 0: unstable at rest
        ({"d11": math.nan}, "d11"),
        ({"wind_cx": -0.5}, "wind_cx"),
        ({"cruise_speed_m_s": 5.0}, "cruise_speed_m_s"),  # above the 0.58 m/s top speed
    ],
)
def test_a_bad_hull_is_refused_in_one_line_naming_the_field(change: dict, field: str) -> None:
    with pytest.raises(ValueError) as e:
        dataclasses.replace(CYBERSHIP2, **change)
    message = str(e.value)
    assert "\n" not in message
    assert message.startswith("hull 'cybership2': ")
    assert field in message
    value = next(iter(change.values()))
    assert repr(value) in message


def test_hull_fields_are_keywords() -> None:
    with pytest.raises(TypeError):
        Hull("x", 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)  # type: ignore[misc]
