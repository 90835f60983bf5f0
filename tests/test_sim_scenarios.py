"""Scenario sets and scenario files (docs/model.md#scenario-sets)."""
import json

import numpy as np
import pytest

from fsmtune.errors import InputError
from fsmtune.sim.scenarios import (Scenario, Sine, get_scenarios, load_scenarios, paper_sim,
                                    paper_table1, whole_period_samples)


def test_paper_table1_terms():
    scs = paper_table1()
    assert [s.name for s in scs] == ["ccd-5hz", "ccd-10hz", "ccd-15hz", "ccd-20hz"]
    # docs/model.md#ilc-trial-length: the shortest whole number of samples holding whole disturbance periods
    assert [s.trial_len for s in scs] == [200, 100, 200, 50]
    for s in scs:
        assert (s.topology, s.ts_s, s.delay_frames, s.noise_rms, s.n_samples) == ("ccd", 1e-3, 1, 0.1, 4000)
        assert s.metric_mask.sum() == 1000 and s.metric_mask[-1000:].all()
        # no control at all: the residual is w itself, RMS 50/sqrt(2) = 35.4 µrad
        w = s.beam_at(s.time)[s.metric_mask]
        assert np.sqrt(np.mean(w ** 2)) == pytest.approx(50 / np.sqrt(2), rel=1e-3)


def test_paper_sim_terms():
    (s,) = paper_sim()
    assert (s.topology, s.delay_frames, s.duration_s, s.metric_start_s) == ("tracking", 0, 10.0, 5.0)
    t = np.array([0.5, 1.0, 2.0])
    assert np.allclose(s.reference_at(t), np.sin(t))
    assert s.disturbance_x2 == -25.0 and s.disturbance_noise == 5.0
    assert s.disturbance[0](0.5) == pytest.approx(33.0)  # 33·sin(π·0.5)
    assert s.trial_len == 0  # sin t is not periodic in samples


def test_whole_period_samples():
    assert whole_period_samples([Sine(1, 7.0)], 1e-3) == 1000
    assert whole_period_samples([Sine(1, 5.0), Sine(1, 20.0)], 1e-3) == 200
    assert whole_period_samples([Sine(1, 15.0)], 5e-4) == 400
    assert whole_period_samples([], 1e-3) == 0


def test_overrides():
    scs = get_scenarios("paper-table1", ts_s=5e-4, delay_frames=2, noise_rms=0.0)
    assert all(s.ts_s == 5e-4 and s.delay_frames == 2 and s.noise_rms == 0 for s in scs)
    assert scs[0].n_samples == 8000 and scs[0].trial_len == 400


def test_roundtrip_dict():
    for s in paper_table1() + paper_sim():
        assert Scenario.from_dict(json.loads(json.dumps(s.to_dict()))) == s


def test_toml_and_json_files(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text('[[scenario]]\nname = "ccd-30hz"\ntopology = "ccd"\n'
                    'beam = [{amplitude = 50.0, freq_hz = 30.0}]\nduration_s = 2.0\n'
                    'metric_start_s = 1.0\nnoise_rms = 0.1\n')
    (s,) = get_scenarios(str(toml))
    assert s.name == "ccd-30hz" and s.beam == (Sine(50.0, 30.0),) and s.trial_len == 100
    js = tmp_path / "s.json"
    js.write_text(json.dumps({"scenario": [s.to_dict()]}))
    assert load_scenarios(js) == (s,)


@pytest.mark.parametrize("text,suffix,needle", [
    ('[[scenario]]\nname = "a"\nbogus = 1\n', ".toml", "bogus"),
    ('[[scenario]]\nname = "a"\ntopology = "loop"\n', ".toml", "topology"),
    ('[[scenario]\n', ".toml", "invalid TOML"),
    ('{"scenario": [{"name": "a", "ts_s": -1}]}', ".json", "ts_s"),
    ('{"scenario": [', ".json", "invalid JSON"),
    ('{"scenario": []}', ".json", "non-empty"),
    ('[[scenario]]\nname = "a"\n[[scenario]]\nname = "a"\n', ".toml", "duplicate"),
])
def test_bad_files(tmp_path, text, suffix, needle):
    p = tmp_path / f"bad{suffix}"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        get_scenarios(str(p))
    assert str(p) in str(exc.value) and needle in str(exc.value)


def test_unknown_name():
    with pytest.raises(InputError, match="valid names"):
        get_scenarios("paper-table9")


def test_every_scenario_field_has_a_check():
    # docs/limits.md: the validation layer knows every key a scenario file may hold
    from dataclasses import fields

    from fsmtune.validate import SCENARIO_KEYS

    assert set(SCENARIO_KEYS) == {f.name for f in fields(Scenario)}
