import importlib.resources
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


def compartment_chain(g_leak: float, g_gap: float, g_inh: float) -> np.ndarray:
    """W of docs/pipeline.md's model, built here from its description (not from sensor_core.network).

    Ten isopotential axon compartments V_1..V_10, each with a leak g_leak and fed by its dendrite as a
    current g_leak d_k; gap junctions g_gap (V_k - V_j) to each neighbour j = k +- 1 (an open chain: VS1
    and VS10 have one neighbour each); VS1 and VS10 inhibit each other by a graded synapse, a current
    g_inh V_partner. Kirchhoff at steady state: sum of currents out = current in, i.e. A V = g_leak d."""
    n = 10
    rows = []
    for k in range(n):
        row = [0.0] * n
        row[k] = g_leak
        for j in (k - 1, k + 1):
            if 0 <= j < n:
                row[k] += g_gap
                row[j] -= g_gap
        rows.append(row)
    rows[0][n - 1] += g_inh
    rows[n - 1][0] += g_inh
    return g_leak * np.linalg.inv(np.array(rows))


def shipped_coupling_file() -> dict:
    return json.loads((importlib.resources.files("resources") / "coupling.json").read_text())


def test_shipped_coupling_is_the_documented_model():
    doc = shipped_coupling_file()
    m = doc["model"]
    assert (m["g_leak"], m["g_gap"], m["g_inh"]) == (1.0, 0.5, 0.25)          # docs/pipeline.md: what we ship
    shipped = np.array(doc["matrix"])
    np.testing.assert_allclose(shipped, compartment_chain(1.0, 0.5, 0.25), atol=1e-6)  # the file: 6 decimals
    np.testing.assert_array_equal(load_coupling(), shipped)                  # and what the pipeline loads


def test_shipped_coupling_has_the_readme_values():
    # docs/pipeline.md "VS network": self 0.58, neighbours 0.155, then 0.04, 0.01, and -0.14 between VS1 and
    # VS10, to the printed precision. These are the cells away from the ends of the chain (VS3..VS8),
    # where every cell has two neighbours on each side; the end cells VS1 and VS10 have one
    # neighbour, so self 0.76 and neighbour 0.20 there.
    w = load_coupling()
    for k in range(2, 8):
        assert round(w[k, k], 2) == 0.58, (k, w[k, k])
    for k in range(2, 7):
        assert round(w[k, k + 1], 3) == round(w[k + 1, k], 3) == 0.155, (k, w[k, k + 1])
    for k in range(1, 7):
        assert round(w[k, k + 2], 2) == 0.04, (k, w[k, k + 2])
    for k in range(0, 7):
        assert round(w[k, k + 3], 2) == 0.01, (k, w[k, k + 3])
    assert round(w[0, 9], 2) == round(w[9, 0], 2) == -0.14
    assert round(w[0, 0], 2) == round(w[9, 9], 2) == 0.76
    assert round(w[0, 1], 2) == round(w[9, 8], 2) == 0.20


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
