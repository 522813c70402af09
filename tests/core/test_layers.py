"""Principled layers: the specular layer's albedo against closed forms, energy kept."""

import numpy as np
import pytest

from goral.core import layers
from goral.core.layers import Layer


def test_a_smooth_layer_reflects_fresnels_share():
    mu = np.linspace(0.1, 1.0, 19)
    assert layers.albedo(0.0, 1.5, mu) == pytest.approx(layers.fresnel(mu, 1.5), abs=2e-3)
    assert layers.albedo(0.0, 1.5, 1.0) == pytest.approx(0.04, abs=1e-4)       # ((η − 1)/(η + 1))²


def test_the_fresnel_term_is_the_dielectrics():
    assert layers.fresnel(1.0, 1.5) == pytest.approx(0.04)
    assert layers.fresnel(1e-6, 1.5) == pytest.approx(1.0, abs=1e-4)             # grazing
    brewster = np.cos(np.arctan(1.5))                                           # p-polarised light vanishes
    s = ((brewster - 1.5 * np.sqrt(1 - (np.sin(np.arccos(brewster)) / 1.5) ** 2))
         / (brewster + 1.5 * np.sqrt(1 - (np.sin(np.arccos(brewster)) / 1.5) ** 2))) ** 2
    assert layers.fresnel(brewster, 1.5) == pytest.approx(s / 2, rel=1e-6)


def test_rougher_layers_reflect_less_at_grazing_and_none_without_reflection():
    mu = np.array([0.2, 0.5, 1.0])
    smooth, rough = layers.albedo(0.2, 1.5, mu), layers.albedo(0.8, 1.5, mu)
    assert (np.diff(smooth) < 0).all() and smooth[0] > rough[0]
    assert layers.effective_eta(1.5, 0.5) == pytest.approx(1.5)
    assert layers.effective_eta(1.5, 0.0) == 1.0 and layers.average(0.5, 1.0) == 0.0


def test_a_white_base_under_layers_keeps_all_the_light():
    """The white furnace: what the layers reflect plus the diffuse part is everything,
    in every direction and over the hemisphere (Cycles: 0.993–0.9996, docs/materials.md)."""
    for layer in (Layer(), Layer(roughness=0.2, eta=1.8), Layer(coat=1.0)):
        assert layer.transport(np.ones((1, 3))) == pytest.approx(np.ones((1, 3)))
    mu = np.linspace(0.05, 1.0, 20)
    plain = Layer()
    assert plain.shown(mu) + layers.albedo(plain.roughness, plain.eta, mu) == pytest.approx(np.ones(20))


def test_metals_show_nothing_and_send_their_colour_on():
    metal = Layer(diffuse=0.0, metal=(0.9, 0.6, 0.3))
    assert metal.shown(np.array([0.3, 1.0])) == pytest.approx([0.0, 0.0])
    assert metal.transport(np.full((1, 3), 0.5)) == pytest.approx(np.array([[0.9, 0.6, 0.3]]))


def test_the_default_layer_takes_its_average_from_the_base():
    plain = Layer()
    under = layers.average(plain.roughness, plain.eta)
    assert 0.05 < under < 0.07                              # GGX at roughness 0.5, IOR 1.5
    assert plain.transport(np.full((1, 3), 0.5)) == pytest.approx(0.5 * (1 - under) + under)
