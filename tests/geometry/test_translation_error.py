"""(26)–(27)."""

import numpy as np

from uvs_cli.geometry.translation import translation_error


def test_translation_error():
    e = translation_error(np.array([330.0, 200.0]), np.array([320.0, 240.0]), 0.5)
    np.testing.assert_allclose(e, [10.0, -40.0, np.log(2.0)], rtol=1e-15)
    np.testing.assert_array_equal(translation_error(np.ones(2), np.ones(2), 1.0), np.zeros(3))
