"""Parameter pytrees: derived quantities, presets, validation errors, pytree behaviour."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtissue import KineticParams, ParameterError, TissueParams, preset


def test_derived_quantities_of_fig3_caption():
    p = preset("fig3")
    # Caption: k_d = 200, k_{-i} = 1000, k_{1,2} = 100 -> delta = 0.2, eps = sigma = 0.1.
    assert math.isclose(p.delta, 0.2) and math.isclose(p.eps, 0.1) and math.isclose(p.sigma, 0.1)
    assert math.isclose(p.K, 0.02)
    assert math.isclose(p.c, p.delta)
    assert math.isclose(p.replace(prefactor="paper").c, p.eps)


def test_replace_accepts_derived_names_and_keeps_reverse_rates():
    p = KineticParams().replace(eps=0.3, delta=0.05, sigma=2.0)
    assert math.isclose(p.eps, 0.3) and math.isclose(p.delta, 0.05) and math.isclose(p.sigma, 2.0)
    assert p.km1 == 1000.0 and p.kmd == 1000.0 and p.km2 == 1000.0


@pytest.mark.parametrize(
    "field, value, fragment",
    [
        ("A", -1.0, "A must be >= 0"),
        ("kp2", -0.5, "kp2 must be >= 0"),
        ("tau", 0.0, "tau must be > 0"),
        ("tau", -2.0, "tau must be > 0"),
        ("B", float("nan"), "B must be finite"),
        ("N", -1, "N must be >= 0"),
        ("N", 1.5, "N must be a non-negative integer"),
        ("omega", 0.0, "omega must be > 0"),
        ("prefactor", "eps", "prefactor must be one of"),
        ("propensity", "pairs", "propensity must be one of"),
    ],
)
def test_bad_values_name_field_and_value(field, value, fragment):
    with pytest.raises(ParameterError) as info:
        KineticParams(**{field: value})
    assert fragment in str(info.value)
    assert repr(value) in str(info.value)


def test_unknown_name_and_preset_are_errors():
    with pytest.raises(ParameterError, match="unknown parameter 'Q'"):
        KineticParams().replace(Q=1)
    with pytest.raises(ParameterError, match="preset must be one of"):
        preset("fig9")


def test_is_a_pytree_under_jit_vmap_grad():
    p = preset("fig4")
    assert not any(isinstance(leaf, str) for leaf in jax.tree_util.tree_leaves(p))
    traces = []

    @jax.jit
    def f(q):
        traces.append(q.prefactor)
        return q.A * q.K / q.B

    assert np.isclose(f(p), 20 * 0.02 / 5)
    # Numbers are traced leaves: a new value reuses the program. Options are static: a new
    # option is a new program (it may change the model's code path).
    f(p.replace(A=30.0))
    assert traces == ["derived"]
    f(p.replace(prefactor="paper"))
    assert traces == ["derived", "paper"]
    scales = jnp.array([1.0, 2.0, 3.0])
    stacked = jax.vmap(lambda k: p.replace(A=p.A * k))(scales)
    np.testing.assert_allclose(jax.vmap(f)(stacked), 20 * 0.02 / 5 * np.asarray(scales), rtol=1e-6)
    g = jax.grad(lambda a: f(p.replace(A=a)))(20.0)
    assert np.isclose(g, 0.02 / 5)


@pytest.mark.parametrize("make, field, values", [
    (KineticParams, "A", (20.0, 30.0, 500.0)),
    (KineticParams, "N", (0, 1, 8)),
    (TissueParams, "noise", (0.0, 0.01, 0.1)),
    (TissueParams, "step_guard", (True, False, True)),
])
def test_a_new_number_is_a_new_input_not_a_new_compilation_under_filter_jit(make, field, values):
    # eqx.filter_jit traces array leaves and compiles anew for every other leaf (a Python
    # float is static to it): numbers must be stored as arrays for one trace to serve.
    traces = []

    @eqx.filter_jit
    def f(q):
        traces.append(1)
        return getattr(q, field) * 2

    out = [f(make(**{field: v})) for v in values]
    assert len(traces) == 1
    np.testing.assert_allclose(np.asarray(out, float), 2 * np.asarray(values, float), rtol=1e-6)


def test_numbers_are_kept_in_float64_on_the_host_whatever_jax_precision():
    # Host-side code (steady states, Hopf points, cost estimates) reads the fields with numpy:
    # a number given as a Python float keeps its float64 value, not a float32 rounding of it.
    p = KineticParams(A=0.1, N=3)
    assert isinstance(p.A, np.float64) and float(p.A) == 0.1
    assert isinstance(p.A, float)  # np.float64 is a float: annotations of floats accept it
    assert p.N.dtype.kind == "i" and range(p.N) == range(3)
    assert KineticParams(A=jnp.float32(0.5)).A.dtype == np.float32
    stacked = jnp.array([1.0, 2.0])
    assert KineticParams(A=stacked).A is stacked  # a jax array is kept as given


def test_a_rate_typed_as_an_integer_is_a_real_number():
    p = KineticParams(A=10, omega=2, N=2)
    assert p.A.dtype == np.float64 and p.omega.dtype == np.float64 and p.N.dtype.kind == "i"
    assert p.omega ** -1 == 0.5  # an integer array would refuse the negative power
    assert TissueParams(step_guard=False).step_guard.dtype == bool
