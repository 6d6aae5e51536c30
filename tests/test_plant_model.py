"""Properties of the Lagrange model (paper-model.md 1.3)."""
import numpy as np
from hypothesis import given, settings, strategies as st

from controller import plant_model as pm

angles = st.floats(-3.2, 3.2, allow_nan=False)
vels = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.tuples(angles, angles, angles), st.sampled_from(["H2", "H1"]), st.booleans())
def test_mass_matrix_symmetric_positive_definite(q, variant, loaded):
    params = pm.load_params(variant) if loaded else pm.nominal_params(variant)
    m = pm.mass_matrix(params, q)
    assert np.allclose(m, m.T)
    assert np.linalg.eigvalsh(m).min() > 0.0
