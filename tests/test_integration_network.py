import json

import numpy as np
import pytest

from sensor_core import fixedpoint as fx
from sensor_core.geometry import N_VS, circle_mask
from sensor_core.integration import WideFieldIntegrator
from sensor_core.network import VSNetwork, chain_coupling, load_coupling


def test_vs_cell_sums_downward_motion_in_its_column_band_only():
    flow = np.zeros((2, 240, 240), np.float32)
    flow[1, :, 48:72] = 1.0              # downward motion in VS3's band
    flow[0, 160:, :] = -2.0              # leftward motion in HSS's band
    d = WideFieldIntegrator().integrate(flow)
    inside = circle_mask()
    assert d[2] == pytest.approx(inside[:, 48:72].sum())
    assert np.all(d[[0, 1, 3, 4, 5, 6, 7, 8, 9]] == 0)
    assert d[12] == pytest.approx(-2.0 * inside[160:, :].sum())
    assert d[10] == 0 and d[11] == 0


def test_motion_outside_the_image_circle_is_ignored():
    flow = np.zeros((2, 240, 240), np.float32)
    flow[:, ~circle_mask()] = 5.0
    assert np.all(WideFieldIntegrator().integrate(flow) == 0)


def test_fixed_point_integration_is_exact_and_saturates():
    flow = np.zeros((2, 240, 240), np.float32)
    flow[1, :, :24] = fx.to_real(fx.Q_MAX - 3)     # Q10.7 values arrive as exact float32 multiples of 1/128
    d = WideFieldIntegrator("fixed").integrate(flow)
    assert d[0] * fx.ONE == (fx.Q_MAX - 3) * circle_mask()[:, :24].sum()     # exact to the last bit
    flow[0] = fx.to_real(fx.Q_MAX)      # HSE's ~17,000 pixels at full scale exceed a 32-bit cell
    d = WideFieldIntegrator("fixed").integrate(flow)
    assert d[11] == fx.ACC_MAX / fx.ONE


def test_coupling_model_shape_matches_the_paper():
    w = load_coupling()
    np.testing.assert_allclose(w, w.T, atol=1e-6)
    for k in range(1, N_VS - 1):
        assert w[k, k] > w[k, k - 1] > 0 and w[k, k] > w[k, k + 1] > 0     # self > neighbours
        assert w[k, k + 1] > 0.2 * w[k, k]                                 # neighbours clearly coupled
    for k in range(N_VS - 2):
        assert w[k, k + 1] > w[k, k + 2]                                   # falls off with distance
    assert w[0, N_VS - 1] < 0 and w[N_VS - 1, 0] < 0                       # VS1 <-> VS10 inhibit
    assert abs(w[4, 0]) < 0.15 * w[4, 4]                                    # distal cells: little
    np.testing.assert_allclose(chain_coupling(0.0, 0.0), np.eye(N_VS))


def test_shipped_coupling_is_the_documented_model():
    doc = json.loads((__import__("importlib").resources.files("resources") / "coupling.json").read_text())
    m = doc["model"]
    np.testing.assert_allclose(load_coupling(), chain_coupling(m["g_gap"], m["g_inh"], m["g_leak"]), atol=1e-6)


@pytest.mark.parametrize("content,message", [
    ("not json", "not valid JSON"),
    ('{"matrx": []}', "missing the 'matrix'"),
    ('{"matrix": [[1, 2], [3, 4]]}', "expected a 10x10"),
    ('{"matrix": "abc"}', "10x10|numeric"),
])
def test_malformed_coupling_file_raises_one_clear_error(tmp_path, content, message):
    p = tmp_path / "w.json"
    p.write_text(content)
    with pytest.raises(ValueError, match=message):
        load_coupling(p)


def test_missing_coupling_file(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_coupling(tmp_path / "nope.json")


def test_hsn_joins_vs10():
    net = VSNetwork(np.eye(N_VS))
    d = np.zeros(13)
    d[10] = 3.0                           # HSN only
    assert net.couple(d)[9] == 3.0 and np.all(net.couple(d)[:9] == 0)
    assert np.all(VSNetwork(np.eye(N_VS), hsn_into_vs10=False).couple(d) == 0)
