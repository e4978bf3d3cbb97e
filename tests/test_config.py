import warnings

import pytest

from dreamsac.config import ConfigError, load_config, parse_overrides


def test_defaults_and_size_rows():
    cfg = load_config()
    assert cfg.model.size == "tiny" and cfg.model.deter == 64
    big = load_config(["12m"])
    assert big.model.deter == 1024 and big.model.units == 256 and big.model.layers == 2


def test_presets_merge_in_order_then_overrides():
    a = load_config(["tiny", "paper"])
    assert a.replay.batch == 50            # paper after tiny wins
    b = load_config(["paper", "tiny"])
    assert b.replay.batch == 4             # tiny after paper wins
    c = load_config(["paper", "tiny"], ["replay.batch=7", "train.steps=1e6", "model.lr=1"])
    assert c.replay.batch == 7
    assert c.train.steps == 1_000_000 and isinstance(c.train.steps, int)
    assert c.model.lr == 1.0 and isinstance(c.model.lr, float)


def test_preset_can_override_a_width_of_its_size_row():
    cfg = load_config(["12m"], ["model.deter=128"])
    assert cfg.model.deter == 128 and cfg.model.units == 256
    cfg = load_config([], ["model.size=12m"])
    assert cfg.model.deter == 1024


def test_unknown_key_names_valid_ones():
    with pytest.raises(ConfigError, match=r"unknown config key 'train.stepz'.*'steps'"):
        load_config([], ["train.stepz=3"])
    with pytest.raises(ConfigError, match=r"unknown config key 'nope'"):
        load_config([], ["nope=1"])


def test_unknown_preset_and_size_name_valid_ones():
    with pytest.raises(ConfigError, match=r"unknown preset 'huge'.*'tiny'"):
        load_config(["huge"])
    with pytest.raises(ConfigError, match=r"unknown model.size '3b'.*'12m'"):
        load_config([], ["model.size=3b"])


def test_type_errors_and_bad_syntax():
    with pytest.raises(ConfigError, match="expects int"):
        load_config([], ["train.steps=lots"])
    with pytest.raises(ConfigError, match="expects bool"):
        load_config([], ["env.shadows=3"])
    with pytest.raises(ConfigError, match="key.path=value"):
        parse_overrides(["train.steps"])
    assert parse_overrides(["a.b=1", "a.c=x", "d=[1, 2]"]) == {"a": {"b": 1, "c": "x"}, "d": [1, 2]}
    for bad in ("1.0", "-0.1"):  # the mass bound is a fraction of the unit inverse mass
        with pytest.raises(ConfigError, match=r"'dreamsac.metric_bound' must be in \[0, 1\)"):
            load_config([], [f"dreamsac.metric_bound={bad}"])
    assert load_config([], ["dreamsac.metric_bound=0"]).dreamsac.metric_bound == 0


def test_precision_is_checked_and_auto_follows_the_hardware(monkeypatch):
    import torch

    from dreamsac.agent import resolve_precision

    with pytest.raises(ConfigError, match="'precision' must be one of float32, bfloat16, auto, got 'bf16'"):
        load_config([], ["precision=bf16"])
    assert load_config([], ["precision=auto"]).precision == "auto"
    cpu = torch.device("cpu")
    for amx, avx512_bf16 in ((True, False), (False, True), (True, True)):  # either native bf16 path
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v, raising=False)
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda v=avx512_bf16: v, raising=False)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # bf16 where it is fast: nothing to say
            assert resolve_precision("float32", cpu) == "float32" and resolve_precision("bfloat16", cpu) == "bfloat16"
            assert resolve_precision("auto", cpu) == "bfloat16"
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_precision("auto", cpu) == "float32"
    # asked for by name on a CPU that emulates it: honoured, with one line that says what to set
    with pytest.warns(UserWarning, match="without AMX or AVX-512 BF16.*precision=auto"):
        assert resolve_precision("bfloat16", cpu) == "bfloat16"
    # the CPU presets ask for auto, so that they never pick the slow path
    for preset in ("probe", "cpu_learn", "cpu_learn_fast"):
        assert load_config([preset], []).precision == "auto"
