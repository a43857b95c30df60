"""Encoder quantisation (ftoc.sensors): the count grid, the error bound, named errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftoc.sensors import ENCODER_PARAMS, Encoder, measure

N = 3
RNG = np.random.default_rng(7)


def _measure(enc, q, noise):
    ep = enc.compile(N)
    y = np.empty(N)
    measure(ep, np.asarray(q, float), np.asarray(noise, float), y)
    return y


def test_default_is_e40h6_5000_with_x4_decoding():
    d = Encoder().resolution(N)
    np.testing.assert_array_equal(d, np.full(N, 2 * math.pi / 20000))
    assert Encoder.quadrature(5000, 1).resolution(N)[0] == 2 * math.pi / 5000


@pytest.mark.parametrize("rounding", ["floor", "nearest"])
@pytest.mark.parametrize("zero", [0.0, 0.123])
def test_measurements_land_on_the_count_grid_within_one_count(rounding, zero):
    counts = [20000, 5000, 1024]
    enc = Encoder(counts_per_rev=counts, zero=zero, rounding=rounding)
    delta = 2 * math.pi / np.array(counts, float)
    for _ in range(200):
        q = RNG.uniform(-4.0, 4.0, N)
        noise = RNG.normal(0.0, 1e-3, N)
        y = _measure(enc, q, noise)
        x = q + noise  # noise then quantise: the encoder sees the noisy angle
        k = (y - zero) / delta
        np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-7)  # on the grid
        err = y - x
        if rounding == "floor":  # the count below: error in (-delta, 0]
            assert np.all(err <= 1e-12) and np.all(err > -delta - 1e-12), err / delta
        else:
            assert np.all(np.abs(err) <= delta / 2 + 1e-12), err / delta
        # and it is the count an integer counter holds: independent floor / round
        kk = np.floor((x - zero) / delta) if rounding == "floor" else \
            np.floor((x - zero) / delta + 0.5)
        np.testing.assert_array_equal(np.round(k), kk)


def test_floor_is_the_count_below_on_both_sides_of_zero():
    enc = Encoder(counts_per_rev=4)  # a count every pi / 2
    y = _measure(enc, [0.1, -0.1, 3.2], np.zeros(N))
    np.testing.assert_allclose(y, [0.0, -math.pi / 2, math.pi], rtol=0, atol=1e-15)


def test_quantise_then_noise_adds_the_noise_to_the_count():
    enc = Encoder(order="quantise_then_noise")
    q = np.array([0.3, -1.2, 2.0])
    noise = np.array([1e-5, -2e-5, 3e-6])
    y = _measure(enc, q, noise)
    np.testing.assert_array_equal(y - noise, _measure(enc, q, np.zeros(N)))
    assert not np.array_equal(y, _measure(Encoder(), q, noise))


def test_unquantised_joint_passes_through():
    enc = Encoder(counts_per_rev=[math.inf, 20000, math.inf])
    q = np.array([0.31234567, 0.31234567, -2.0])
    y = _measure(enc, q, np.zeros(N))
    assert y[0] == q[0] and y[2] == q[2] and y[1] != q[1]
    assert ENCODER_PARAMS.unpack(N, enc.compile(N))["delta"][0] == 0.0


@pytest.mark.parametrize("kw, key", [
    ({"counts_per_rev": 0}, "plant.encoder.counts_per_rev"),
    ({"counts_per_rev": -5000}, "plant.encoder.counts_per_rev"),
    ({"counts_per_rev": [20000, 0, 20000]}, "plant.encoder.counts_per_rev"),
    ({"counts_per_rev": 1000.5}, "plant.encoder.counts_per_rev"),
    ({"counts_per_rev": math.nan}, "plant.encoder.counts_per_rev"),
    ({"counts_per_rev": [1, 2]}, "plant.encoder.counts_per_rev"),
    ({"zero": math.nan}, "plant.encoder.zero"),
    ({"rounding": "ceil"}, "plant.encoder.rounding"),
    ({"order": "both"}, "plant.encoder.order"),
])
def test_bad_encoder_is_named(kw, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        Encoder(**kw).compile(N)


def test_bad_decoding_is_named():
    with pytest.raises(ValueError, match=r"plant\.encoder\.decoding"):
        Encoder.quadrature(5000, 3)
