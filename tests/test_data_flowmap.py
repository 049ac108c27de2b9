"""VideoJAM flow maps: the documented colours, and the RGB -> flow round trip."""

import numpy as np
import pytest

from flowvla_bench.data.flowmap import FlowMapConfig, flow_to_rgb, magnitude_norm, rgb_to_flow

H = W = 128
SCALE = 0.15 * np.hypot(H, W)  # |f| that maps to m_norm = 1


def _random_flow(rng, max_norm):
    mag = rng.uniform(0, max_norm * SCALE, (H, W))
    ang = rng.uniform(-np.pi, np.pi, (H, W))
    return np.stack([mag * np.cos(ang), mag * np.sin(ang)], -1)


def test_colours_follow_the_videojam_convention():
    flow = np.zeros((H, W, 2))
    flow[0, 0] = (SCALE, 0)  # right, full magnitude: hue 0 = red
    flow[0, 1] = (0, SCALE)  # down (v > 0): hue 90
    flow[0, 2] = (-SCALE / 2, 0)  # left, half magnitude: hue 180 = cyan at value 0.5
    flow[0, 3] = (10 * SCALE, 0)  # saturates
    rgb = flow_to_rgb(flow)
    assert rgb[1, 1].tolist() == [0, 0, 0], "static pixels are black (S=1, V=m_norm)"
    assert rgb[0, 0].tolist() == [255, 0, 0]
    assert rgb[0, 1].tolist() in ([127, 255, 0], [128, 255, 0])  # 127.5
    assert rgb[0, 2].tolist() in ([0, 127, 127], [0, 127, 128], [0, 128, 128])
    assert rgb[0, 3].tolist() == [255, 0, 0]
    white = flow_to_rgb(flow, FlowMapConfig(mapping="saturation"))
    assert white[1, 1].tolist() == [255, 255, 255], "saturation mapping: static is white"
    assert magnitude_norm(flow)[0, 2] == pytest.approx(0.5)


@pytest.mark.parametrize("mapping", ["value", "saturation"])
@pytest.mark.parametrize("max_norm", [1.0, 0.05])
def test_round_trip_is_exact_up_to_quantisation_below_saturation(mapping, max_norm):
    config = FlowMapConfig(mapping=mapping)
    flow = _random_flow(np.random.default_rng(0), max_norm * 0.999)
    back = rgb_to_flow(flow_to_rgb(flow, config), config)
    err = np.linalg.norm(back - flow, axis=-1)
    # Half a level in magnitude (the brightest channel), plus the hue fraction
    # (mid - lo) / (hi - lo) off by up to 1 / (255 m_norm) when both channels round, i.e.
    # 60 deg / (255 m_norm) of direction at magnitude m_norm * SCALE:
    # |err| <= (0.5 + pi / 3) * SCALE / 255, whatever the magnitude.
    bound = (0.5 + np.pi / 3) * SCALE / 255
    assert err.max() <= bound * 1.01, f"round-trip error {err.max():.4f} px > {bound:.4f} px"
    assert err.mean() < bound / 2


def test_saturated_pixels_keep_their_direction_and_clip_magnitude():
    flow = np.zeros((H, W, 2))
    flow[..., 0], flow[..., 1] = 3 * SCALE, -3 * SCALE
    back = rgb_to_flow(flow_to_rgb(flow))
    assert np.allclose(np.linalg.norm(back, axis=-1), SCALE, rtol=1e-6)
    assert np.allclose(np.degrees(np.arctan2(back[..., 1], back[..., 0])), -45, atol=0.3)


def test_smaller_sigma_uses_more_levels_for_small_motions():
    flow = np.zeros((H, W, 2))
    flow[..., 0] = 2.0  # a 2 px motion
    assert flow_to_rgb(flow).max() == 19  # 2 / 27.15 px of 255 levels at sigma = 0.15
    assert flow_to_rgb(flow, FlowMapConfig(sigma=0.03)).max() == 94


def test_bad_input_is_rejected_with_the_expected_shapes():
    with pytest.raises(ValueError, match="sigma"):
        FlowMapConfig(sigma=0)
    with pytest.raises(ValueError, match="mapping"):
        FlowMapConfig(mapping="hue")
    with pytest.raises(ValueError, match=r"\(\.\.\., H, W, 2\)"):
        flow_to_rgb(np.zeros((4, 4, 3)))
    with pytest.raises(ValueError, match="uint8"):
        rgb_to_flow(np.zeros((4, 4, 3), dtype=np.float32))
