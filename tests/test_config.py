import re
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
        with pytest.raises(ConfigError, match=r"'research.metric_kinetic.metric_bound' must be in \[0, 1\)"):
            load_config([], [f"research.metric_kinetic.metric_bound={bad}"])
    assert load_config([], ["research.metric_kinetic.metric_bound=0"]).research.metric_kinetic.metric_bound == 0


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


# Every setting the DreamSAC paper states, with its place in the paper (Supp. C: Table 7
# "Hyperparameters used for DreamSAC training", C.2 architectures, the pseudocode's adaptation).
PAPER = {
    "replay.batch": 50, "replay.length": 64,                                        # Table 7
    "train.steps": 2_000_000,                                                       # Table 7 (pretraining)
    "model.lr": 1e-4, "behavior.actor_lr": 3e-5, "behavior.critic_lr": 3e-5,        # Table 7
    "model.clip": 100.0, "behavior.clip": 100.0,                                    # Table 7
    **{f"model.loss_scales.{k}": 1.0 for k in ("image", "vector", "reward", "cont")},   # Table 7, prediction
    "model.loss_scales.dyn": 0.5, "model.loss_scales.rep": 0.1, "model.loss_scales.vr": 1.0,   # Table 7
    "dreamsac.vr_temperature": 0.07, "explore.smooth": 0.01, "explore.t_anneal": 0.0,  # Table 7 (0: Table 8)
    "dreamsac.dt": 0.1,                                                             # Table 7
    "dreamsac.encoder": "savi", "dreamsac.slots": 6, "dreamsac.slot_iters": 3,      # C.2 SAVi
    "dreamsac.slot_dim": 128, "dreamsac.coord_dim": 64,
    "research.variants": [], "dreamsac.hamiltonian": "lie",                         # C.2 and 3.2: H_phi, no variant
    "dreamsac.h_layers": 4, "dreamsac.h_heads": 4, "dreamsac.h_width": 128,
    "dreamsac.g_hidden": 128,                                                       # C.2 input matrix
    "dreamsac.train_integrator": "euler", "dreamsac.imag_integrator": "leapfrog",   # B.2
    "model.group_lr.prior_std": 0.0, "model.group_lr.dynamics": 0.0,               # Table 7: one world-model lr
    "behavior.units": 256, "behavior.layers": 4, "behavior.act": "elu",             # C.2 actor & critic
    "behavior.actor_dist": "tanh_normal",
    "adapt.hamiltonian_lr": 1e-5,                                                   # C, pseudocode
}


def _flat(tree: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in tree.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def test_paper_preset_holds_every_stated_setting_after_any_preset():
    """`paper` states each of the paper's settings itself, so that it holds them over a size
    preset and over presets that change them (probe: 3 slots, lr 3e-4; tiny: batch 4); each one
    has its source in docs/config.md; the defaults are not the paper's where the paper departs
    from DreamerV3."""
    from pathlib import Path

    from dreamsac.config import read_file

    for before in ([], ["12m"], ["probe"], ["tiny"], ["cpu_learn_fast"]):
        cfg = _flat(load_config([*before, "paper"]).to_dict())
        wrong = {k: (cfg[k], v) for k, v in PAPER.items() if cfg[k] != v or type(cfg[k]) is not type(v)}
        assert not wrong, (before, wrong)
    preset = _flat(read_file()["presets"]["paper"])
    assert set(preset) == set(PAPER)                    # nothing stated twice here and not there
    doc = Path(__file__).parents[1].joinpath("docs", "config.md").read_text()
    section = doc[doc.index("## The `paper` preset"):]
    rows = {line.split("`")[1]: line.split("|") for line in section.splitlines() if line.startswith("| `")}
    assert set(PAPER) <= set(rows), sorted(set(PAPER) - set(rows))
    unsourced = [k for k in PAPER if not re.search(r"Table 7|C\.2|Supp\. [BC]", rows[k][3])]   # | key | value | source |
    assert not unsourced, unsourced
    default = _flat(load_config().to_dict())            # the paper preset opts in; defaults stay DreamerV3's
    assert (default["model.clip"], default["behavior.units"], default["behavior.layers"], default["behavior.act"],
            default["behavior.actor_dist"], default["replay.batch"]) == (1000.0, 0, 0, "silu", "normal", 16)


def test_behavior_network_keys_are_checked():
    for key, bad, match in (("behavior.act", "relu", r"'behavior.act' must be one of silu, elu, got 'relu'"),
                            ("behavior.actor_dist", "beta",
                             r"'behavior.actor_dist' must be one of normal, tanh_normal, got 'beta'"),
                            ("behavior.units", "-1", r"'behavior.units' must be >= 0, got -1"),
                            ("behavior.layers", "2.5", r"'behavior.layers' expects int")):
        with pytest.raises(ConfigError, match=match):
            load_config([], [f"{key}={bad}"])
    cfg = load_config(["12m"], ["behavior.act=elu", "behavior.actor_dist=tanh_normal", "behavior.units=0"])
    assert (cfg.behavior.act, cfg.behavior.actor_dist, cfg.behavior.units) == ("elu", "tanh_normal", 0)


def test_choice_names_are_the_ones_the_code_builds():
    """config.CHOICES is what validation accepts; the activations and actor distributions the
    networks can build must be exactly those names."""
    from dreamsac.behavior import Actor
    from dreamsac.config import CHOICES
    from dreamsac.nets import ACTIVATIONS

    assert set(ACTIVATIONS) == set(CHOICES["behavior.act"])
    assert tuple(Actor.DISTS) == tuple(CHOICES["behavior.actor_dist"])
