"""Bad input on the command line, in --set and in a run's config.yaml (issue 42, item 5): one
line on stderr naming the setting, option or file, exit status 2, no traceback, and nothing
written or deleted before the check. Most checks fire before a model is built; the run
directories here are a saved config.yaml and a stand-in checkpoint file."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from dreamsac import cli
from dreamsac.cli import main
from dreamsac.config import SEED_MAX, load_config, parse_overrides
from dreamsac.errors import ConfigError
from dreamsac.rundir import RunLock

TINY = ["--preset", "tiny", "--env", "probe:pendulum"]


def run(argv: list[str], capsys) -> tuple[int, list[str], str]:
    """main(argv) -> (exit status, the non-empty stderr lines, stdout). Usage errors leave main
    as a SystemExit (code 2), like argparse's; everything else is main's return value."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, [line for line in err.splitlines() if line.strip()], out


def refused(argv: list[str], capsys, *words: str) -> str:
    """Assert that argv exits 2 with one line, no traceback, holding every word; -> the line."""
    code, lines, _ = run(argv, capsys)
    assert code == 2, (code, lines)
    assert len(lines) == 1, lines
    assert "Traceback" not in lines[0]
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


def saved_run(directory: Path, checkpoint: bool = True, **sections) -> Path:
    """A run directory as far as the config routes look: config.yaml (a tiny probe run's, with
    `sections` merged in) and, if `checkpoint`, a stand-in checkpoint.pt."""
    directory.mkdir(parents=True, exist_ok=True)
    cfg = load_config(["tiny"], ["env.name=probe:pendulum"]).to_dict()
    for key, value in sections.items():
        cfg[key] = {**cfg[key], **value} if isinstance(value, dict) else value
    (directory / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    if checkpoint:
        (directory / "checkpoint.pt").write_bytes(b"stand-in")
    return directory


# ----------------------------------------------------------------------------- 1. a key below a value
def test_a_key_below_a_value_in_set_is_one_line(capsys):
    refused(["config", "--set", "train.steps=5", "train.steps.x=1"], capsys, "train.steps", "drop one")
    refused(["config", "--set", "train.steps.x=1", "train.steps=5"], capsys, "train.steps", "drop one")
    refused(["config", "--set", "train.steps.x=1"], capsys, "'train.steps' is a setting", "no key 'x'")
    with pytest.raises(ConfigError, match="train.steps"):
        parse_overrides(["train.steps=5", "train.steps.x.y=1"])
    assert parse_overrides(["train.steps=5", "train.steps=6"]) == {"train": {"steps": 6}}  # the last one wins


# ----------------------------------------------------------------------------- 2. seeds
@pytest.mark.parametrize("seed", ["-1", str(SEED_MAX + 1), str(2**32), "1180591620717411303424"])
def test_seeds_outside_0_to_2_31_are_refused_everywhere(seed, tmp_path, capsys):
    refused(["config", "--seed", seed], capsys, "'seed'", str(SEED_MAX))
    refused(["config", "--set", f"seed={seed}"], capsys, "'seed'", str(SEED_MAX))
    refused(["train", *TINY, "--logdir", str(tmp_path / "r"), "--seed", seed], capsys, "'seed'")
    refused(["collect", "--env", "probe:pendulum", "--out", str(tmp_path / "c"), "--seed", seed], capsys, "--seed")
    refused(["evaluate", str(tmp_path / "r"), "--seed", seed], capsys, "--seed", str(SEED_MAX))
    assert not (tmp_path / "r").exists() and not (tmp_path / "c").exists()


def test_a_seed_in_a_config_file_is_checked_and_the_file_named(tmp_path, capsys):
    run_dir = saved_run(tmp_path / "r", seed=2**40)
    refused(["train", "--logdir", str(run_dir), "--resume"], capsys, "'seed'", "config.yaml")
    assert load_config([], [f"seed={SEED_MAX}"]).seed == SEED_MAX


# ----------------------------------------------------------------------------- 3. devices
def test_a_device_of_another_form_is_refused(tmp_path, capsys):
    for argv in (["config", "--device", "tpu9"], ["config", "--set", "device=cuda:x"],
                 ["train", *TINY, "--logdir", str(tmp_path / "r"), "--device", "tpu9"]):
        refused(argv, capsys, "'device'", "auto, cpu, cuda, cuda:N")
    assert not (tmp_path / "r").exists()


def test_a_device_this_machine_lacks_is_refused_before_the_run_directory_is_touched(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)
    old = saved_run(tmp_path / "old")
    before = (old / "config.yaml").read_text()
    refused(["train", *TINY, "--logdir", str(old), "--overwrite", "--device", "cuda"], capsys,
            "'cuda' is not available", "--device cpu")
    refused(["train", *TINY, "--logdir", str(tmp_path / "new"), "--set", "device=cuda:0"], capsys, "'cuda:0'")
    assert (old / "checkpoint.pt").read_bytes() == b"stand-in" and (old / "config.yaml").read_text() == before
    assert not (tmp_path / "new").exists()
    code, _, out = run(["config", "--device", "cuda"], capsys)  # config checks the form only: for another machine
    assert code == 0 and "device: cuda" in out
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    refused(["train", *TINY, "--logdir", str(tmp_path / "new"), "--device", "cuda:2"], capsys,
            "'cuda:2' does not exist", "cuda:0 to cuda:1")


# ----------------------------------------------------------------------------- 4. model sizes
def test_a_model_too_large_to_allocate_is_one_line_naming_the_size_settings(tmp_path, capsys):
    line = refused(["train", *TINY, "--logdir", str(tmp_path / "r"), "--set", "model.units=1e12", "threads=1",
                    "train.progress=false"], capsys, "could not be allocated", "model.units", "model.size")
    assert "TiB" in line
    refused(["config", "--set", "model.units=1e30"], capsys, "'model.units'", "64-bit")
    refused(["config", "--set", "model.units=64.5"], capsys, "'model.units' expects int")


def test_allocation_errors_map_to_one_line_and_other_runtime_errors_do_not():
    cuda = torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 20.00 GiB. GPU 0 has a total capacity "
                                  "of 79.1 GiB of which 3.2 GiB is free.")
    assert "tried to allocate 20.00 GiB" in cli._error_line(cuda)
    assert "could not be allocated" in cli._error_line(MemoryError())
    assert cli._error_line(RuntimeError("mat1 and mat2 shapes cannot be multiplied (2x3 and 4x5)")) is None
    assert cli._error_line(TypeError("boom")) is None


# ----------------------------------------------------------------------------- 5. evaluate's options
@pytest.mark.parametrize("option, value, words", [
    ("--horizons", ["0", "-5"], ("--horizons", ">= 1")),
    ("--horizons", ["16", "-5"], ("--horizons", "-5")),
    ("--episodes", ["0"], ("--episodes", ">= 1")),
    ("--max-steps", ["0"], ("--max-steps",)),
    ("--windows", ["0"], ("--windows",)),
    ("--drift-steps", ["0"], ("--drift-steps",)),
    ("--view-states", ["0"], ("--view-states",)),
    ("--vpt-steps", ["0"], ("--vpt-steps",)),
    ("--vpt-sequences", ["-1"], ("--vpt-sequences",)),
    ("--h-drift-steps", ["0"], ("--h-drift-steps",)),
    ("--context", ["-1"], ("--context", ">= 0")),
    ("--poly-degree", ["0"], ("--poly-degree", "1 to 5")),
    ("--poly-degree", ["6"], ("--poly-degree", "1 to 5")),
    ("--vpt-threshold", ["0"], ("--vpt-threshold", "> 0")),
    ("--vpt-threshold", ["nan"], ("--vpt-threshold",)),
])
def test_evaluate_options_out_of_range_are_one_line(option, value, words, tmp_path, capsys):
    run_dir = saved_run(tmp_path / "r")
    refused(["evaluate", str(run_dir), option, *value], capsys, "dreamsac evaluate:", *words)
    assert sorted(p.name for p in run_dir.iterdir()) == ["checkpoint.pt", "config.yaml"]  # no eval/ written


# ----------------------------------------------------------------------------- 6. collect's options
@pytest.mark.parametrize("option, value", [("--episodes", "0"), ("--episodes", "-1"), ("--steps", "0"),
                                           ("--size", "0"), ("--size", "10"), ("--size", "48")])
def test_collect_options_out_of_range_are_one_line(option, value, tmp_path, capsys):
    refused(["collect", "--env", "probe:pendulum", "--out", str(tmp_path / "c"), option, value], capsys,
            "dreamsac collect:", option)
    assert not (tmp_path / "c").exists()


# ----------------------------------------------------------------------------- 7. config checks the env
def test_config_refuses_an_env_that_train_refuses(tmp_path, capsys):
    refused(["config", "--set", "env.name=probe:nope"], capsys, "unknown environment 'probe:nope'")
    refused(["config", "--env", "probe:spring?radius=banana"], capsys, "radius")
    refused(["config", "--env", "probe:pendulum", "--variant", "nope"], capsys, "unknown variant 'nope'")
    refused(["config", "--set", "env.split=sideways"], capsys, "env.split")
    refused(["train", *TINY, "--logdir", str(tmp_path / "r"), "--set", "env.name=probe:nope"], capsys,
            "unknown environment 'probe:nope'")
    assert not (tmp_path / "r").exists()
    code, _, out = run(["config", "--env", "probe:spring?radius=0.6"], capsys)
    assert code == 0 and "probe:spring?radius=0.6" in out


# ----------------------------------------------------------------------------- 8. errors in a config file
@pytest.mark.parametrize("sections, words", [
    ({"train": {"steps": "banana"}}, ("'train.steps' expects int", "config.yaml")),
    ({"train": {"stepz": 3}}, ("unknown config key 'train.stepz'", "config.yaml")),
    ({"model": 5}, ("'model'", "config.yaml", "mapping")),
    ({"replay": {"batch": 0}}, ("'replay.batch' must be > 0", "config.yaml")),
])
def test_errors_in_a_saved_config_name_the_file_and_the_key(sections, words, tmp_path, capsys):
    src = saved_run(tmp_path / "src", **sections)
    refused(["train", "--logdir", str(src), "--resume"], capsys, *words)
    refused(["evaluate", str(src)], capsys, *words)
    refused(["finetune", "--from", str(src), "--mode", "finetune", "--logdir", str(tmp_path / "ft")], capsys, *words)
    assert not (tmp_path / "ft").exists()


# ----------------------------------------------------------------------------- 9. a second Ctrl-C
def test_a_keyboard_interrupt_is_one_line_and_exit_130(monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_dispatch", interrupted)
    code, lines, _ = run(["config"], capsys)
    assert code == 130 and lines == ["dreamsac: interrupted"]


# ----------------------------------------------------------------------------- 10. resume of a run in use
def test_resume_of_a_directory_in_use_says_in_use_before_its_first_checkpoint(tmp_path, capsys):
    busy = saved_run(tmp_path / "busy", checkpoint=False)      # a run that started and has not saved yet
    with RunLock(busy):                                        # flock: a second open file conflicts, same process too
        for command in ("train", "pretrain", "finetune", "fit"):
            refused([command, "--logdir", str(busy), "--resume"], capsys, "in use", str(busy))
    refused(["train", "--logdir", str(busy), "--resume"], capsys, "nothing to resume")  # lock released
    refused(["train", "--logdir", str(tmp_path / "none"), "--resume"], capsys, "nothing to resume")
    assert not (tmp_path / "none").exists()


# ----------------------------------------------------------------------------- 11. source = destination
@pytest.mark.parametrize("source", ["R", "R/checkpoint.pt", "R/checkpoint.prev.pt", "R/../R", "R/."])
def test_an_adaptation_into_its_own_source_is_refused_before_anything_is_deleted(source, tmp_path, capsys,
                                                                                 monkeypatch):
    monkeypatch.chdir(tmp_path)
    src = saved_run(tmp_path / "R")
    (src / "checkpoint.prev.pt").write_bytes(b"stand-in")
    before = {p.name: p.read_bytes() for p in src.iterdir()}
    logdir = str(tmp_path / "R")
    refused(["finetune", "--from", source, "--mode", "finetune", "--logdir", logdir, "--overwrite"], capsys,
            "--from", "--logdir", "replace")
    refused(["fit", "--from", source, "--mode", "finetune", "--data", str(tmp_path), "--logdir", "R", "--overwrite"],
            capsys, "--from", "--logdir")
    assert {p.name: p.read_bytes() for p in src.iterdir()} == before


# ----------------------------------------------------------------------------- the old one-liners exit 2 now
def test_contradicting_run_options_exit_2_in_one_line(tmp_path, capsys):
    refused(["train", "--logdir", str(tmp_path), "--resume", "--overwrite"], capsys, "--resume", "--overwrite")
    refused(["train", *TINY, "--logdir", str(tmp_path / "r"), "--split", "test"], capsys, "--split needs --variant")
    refused(["finetune", "--logdir", str(tmp_path / "r"), "--mode", "finetune"], capsys, "--from and --mode")


def test_help_texts_state_the_ranges(capsys):
    for command in ("train", "collect", "evaluate", "config"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"random seed, 0 to {SEED_MAX}" in text and "cuda:N" in text and "episodes, >= 1" in text


# ----------------------------------------------------------------------------- --method hgn, fit's data
def test_method_hgn_is_dreamsac_with_the_hgn_preset_after_the_others_and_before_the_overrides():
    """`--method hgn` (issue 41's HGN reference) = method dreamsac + the hgn preset merged last,
    whichever route names it (--method, --set, a preset); a later --set still wins."""
    want = load_config(["probe", "hgn"], ["model.lr=0.001"]).to_dict()
    assert load_config(["probe"], ["method=hgn", "model.lr=0.001"]).to_dict() == want
    assert load_config(["hgn", "probe"], ["method=hgn", "model.lr=0.001"]).to_dict() == want
    assert want["method"] == "dreamsac" and want["research"]["sysid"]["initial_encoder"] == "stacked"
    assert want["model"]["lr"] == 0.001 and want["dreamsac"]["h_width"] == 250
    assert load_config(["probe"], ["method=hgn"]).to_dict() != load_config(["probe"], ["method=dreamsac"]).to_dict()


def test_method_hgn_prints_the_resolved_config_and_is_refused_by_train(capsys):
    code, lines, out = run(["config", "--preset", "probe", "--method", "hgn"], capsys)
    assert code == 0 and not lines
    printed = yaml.safe_load(out)
    assert printed["method"] == "dreamsac" and printed["research"]["variants"] == ["separable_mlp", "sysid"]
    for command in ("train", "pretrain"):
        refused([command, "--logdir", "/nonexistent/run", *TINY, "--method", "hgn"], capsys, "does not act",
                "dreamsac fit --method hgn")


def test_fit_refuses_episodes_collected_from_another_env(tmp_path, capsys):
    """A dataset from probe:pendulum fitted under the default env (dmc:walker_walk) would be
    scored by `evaluate` on walker: one line naming dataset.json and the --env to give; a
    dataset.json that is not the collector's is one line too. No run directory is made."""
    data = tmp_path / "pend"
    assert main(["collect", "--env", "probe:pendulum", "--out", str(data), "--episodes", "1", "--steps", "8"]) == 0
    capsys.readouterr()
    logdir = tmp_path / "fitted"
    line = refused(["fit", "--data", str(data), "--logdir", str(logdir), "--preset", "tiny"], capsys,
                   "dataset.json", "probe:pendulum", "dmc:walker_walk", "--env probe:pendulum")
    assert str(data) in line and not logdir.exists()
    (data / "dataset.json").write_text("{not json")
    refused(["fit", "--data", str(data), "--logdir", str(logdir), *TINY], capsys, "dataset.json", "not valid JSON")
    assert not logdir.exists()
