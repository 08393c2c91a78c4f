"""Excitation signals: the thesis's square waves, multisines within their band, steps."""

from __future__ import annotations

import numpy as np
import pytest

from tdcr.sysid.excitation import ExcitationConfig, excitation_commands


def test_square_wave_holds_uniform_levels_for_ten_samples():
    commands = excitation_commands(ExcitationConfig(seed=1), 36_000, n_commands=2)
    assert commands.shape == (36_000, 2)
    levels = commands[::10]
    np.testing.assert_array_equal(np.repeat(levels, 10, axis=0), commands)
    # Uniform on ±8 mm: mean 0, variance 64/3, the pairs independent.
    assert np.abs(levels.mean(axis=0)).max() < 0.25
    assert levels.var(axis=0) == pytest.approx([64 / 3] * 2, rel=0.05)
    assert abs(np.corrcoef(levels.T)[0, 1]) < 0.05


def test_same_seed_same_signal_other_seed_other_signal():
    a = excitation_commands(ExcitationConfig(kind="multisine", seed=4), 1000, n_commands=2)
    b = excitation_commands(ExcitationConfig(kind="multisine", seed=4), 1000, n_commands=2)
    c = excitation_commands(ExcitationConfig(kind="multisine", seed=5), 1000, n_commands=2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_multisine_peaks_at_the_amplitude_with_its_energy_in_band():
    config = ExcitationConfig(kind="multisine", band_hz=(0.5, 4.0), n_tones=30, amplitude_mm=6.0)
    commands = excitation_commands(config, 8000, n_commands=2)
    np.testing.assert_allclose(np.abs(commands).max(axis=0), 6.0)
    spectrum = np.abs(np.fft.rfft(commands[:, 0])) ** 2
    frequencies = np.fft.rfftfreq(8000, d=1 / 40)
    in_band = (frequencies >= 0.45) & (frequencies <= 4.05)
    assert spectrum[in_band].sum() / spectrum.sum() > 0.95


def test_step_is_zero_then_the_amplitude_on_pair_a():
    commands = excitation_commands(
        ExcitationConfig(kind="step", amplitude_mm=4.0, step_time_s=1.0), 200, n_commands=2
    )
    np.testing.assert_array_equal(commands[:40], 0.0)
    np.testing.assert_array_equal(commands[40:, 0], 4.0)
    np.testing.assert_array_equal(commands[:, 1], 0.0)


@pytest.mark.parametrize(
    "kwargs", [{"kind": "chirp"}, {"amplitude_mm": 0.0}, {"band_hz": (3.0, 1.0)}, {"hold_samples": 0}]
)
def test_bad_excitation_settings_are_refused(kwargs):
    with pytest.raises(ValueError):
        ExcitationConfig(**kwargs)


def test_band_above_nyquist_is_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        excitation_commands(ExcitationConfig(kind="multisine", band_hz=(1.0, 25.0)), 100, n_commands=2)


@pytest.mark.parametrize("kind", ["square", "multisine", "step"])
def test_excitation_has_one_signal_per_motor(kind):
    """Four motors (a two-section robot): four columns within ±amplitude, independent signals
    except for the step, which moves the first motor only. Over 4,000 samples a square wave
    has 400 independent levels, so two columns correlate by about 1/√400 = 0.05 (the slow
    multisine tones a little more); identical or mirrored columns would give ±1."""
    commands = excitation_commands(ExcitationConfig(kind=kind, seed=3), 4000, n_commands=4)
    assert commands.shape == (4000, 4) and np.abs(commands).max() <= 8.0 + 1e-12
    if kind == "step":
        assert np.all(commands[:, 1:] == 0) and commands[-1, 0] == 8.0
    else:
        correlation = np.corrcoef(commands.T)[np.triu_indices(4, 1)]
        assert np.abs(correlation).max() < 0.4
