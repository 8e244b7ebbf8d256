"""The run-time checks of the shape annotations are on in every test run (pyproject's
``--jaxtyping-packages``): a call that breaks an annotation fails, where without the checks
it would run."""

import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import TypeCheckError

from jaxtissue import ParameterError, preset
from jaxtissue.kinetics import cell_rhs
from jaxtissue.patterns import correlation_length


def test_a_shape_that_breaks_an_annotation_is_refused():
    # x and x(t - tau) share their shape "*C"; (3,) against (1,) would broadcast silently.
    p = preset("fig2a")
    assert cell_rhs(0.0, jnp.ones(3), jnp.ones(3), p).shape == (3,)
    with pytest.raises(TypeCheckError, match="cell_rhs"):
        cell_rhs(0.0, jnp.ones(3), jnp.ones(1), p)


def test_a_dtype_that_breaks_an_annotation_is_refused():
    with pytest.raises(TypeCheckError, match="correlation_length"):
        correlation_length(np.arange(4), np.ones(4))


def test_the_library_names_what_it_checks_itself():
    # r and c are annotated as 1-D of any length: the function's own check of their lengths,
    # naming them, is what a caller sees.
    with pytest.raises(ParameterError, match="r and c must be 1-D of the same length"):
        correlation_length(np.zeros(3), np.zeros(4))
