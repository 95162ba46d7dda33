"""The flags of ``rmdata collect`` and ``rmdata eval`` come from their config dataclasses: every field a flag, every
flag a field, today's spellings kept, each flag's value back in its field; a config's problems reported all at once;
the checked plan made once per run."""

from __future__ import annotations

import argparse
import pickle
from dataclasses import MISSING, fields
from pathlib import Path
from typing import Literal, get_args, get_origin, get_type_hints

import pytest

from rmdata.cli import flags
from rmdata.cli.main import build_parser, main
from rmdata.collect import config as collect_config
from rmdata.collect.collector import run_collect
from rmdata.collect.config import (
    AnnotatorName,
    CollectConfig,
    CollectPlan,
    ImageFormat,
    RepresentationName,
    TeacherName,
    validate_config,
)
from rmdata.errors import ConfigError
from rmdata.testing.fake_sim import FakeStackSim
from rmdata.train.eval import EvalConfig, run_eval

CONFIGS = {"collect": CollectConfig, "eval": EvalConfig}
# eval's arguments that are no field of EvalConfig: what `eval report` takes, and --paper (the report's quoted rows).
EVAL_ONLY = {"action", "runs", "paper"}
# Every flag as today's CLI spells it (the README's Commands section; scripts call them).
TODAY = {
    "collect": {"--task", "--episodes", "--out", "--teacher", "--teacher-url", "--teacher-model", "--teacher-option",
                "--annotator", "--live-view", "--hints", "--seed", "--max-rounds", "--keep-failed", "--executor",
                "--min-hints", "--ray-address", "--ray-cpus-per-actor", "--transfer", "--end-on-parse-error",
                "--teacher-noise", "--scene-source", "--view", "--variant", "--image-size", "--image-format",
                "--workers",
                "--representation", "--no-progress", "--fold-rewrite", "--rewrite-url", "--rewrite-model"},
    "eval": {"--policy", "--policy-url", "--policy-model", "--policy-option", "--tasks", "--episodes", "--view",
             "--seed", "--max-rounds", "--workers", "--representation", "--image-size", "--out", "--paper",
             "--no-progress"},
}


def subparser(command: str) -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[command]


def options(command: str) -> dict[str, argparse.Action]:
    """The subcommand's arguments by destination, without -h."""
    return {a.dest: a for a in subparser(command)._actions if not isinstance(a, argparse._HelpAction)}


def field_default(f):
    return f.default_factory() if f.default is MISSING else f.default


def help_text(command: str, capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    assert exit_.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse wraps lines: compare word by word


@pytest.mark.parametrize("command", ["collect", "eval"])
def test_the_help_is_the_dataclass(command, capsys):
    cls, acts = CONFIGS[command], options(command)
    names = {f.name for f in fields(cls)}
    assert names <= set(acts), f"fields without a flag: {names - set(acts)}"
    extra = set(acts) - names - (EVAL_ONLY if command == "eval" else set())
    assert not extra, f"flags without a field: {extra}"
    text, hints = help_text(command, capsys), get_type_hints(cls)
    formatter = subparser(command)._get_formatter()
    for f in fields(cls):
        act, tp, default = acts[f.name], hints[f.name], field_default(f)
        assert act.option_strings[0] in text
        if get_origin(tp) is Literal:
            assert tuple(act.choices) == get_args(tp)
            assert "{" + ",".join(get_args(tp)) + "}" in text  # the help lists the choices
        else:
            assert act.choices is None
        if isinstance(default, bool):
            assert act.default is default and act.nargs == 0
        elif f.metadata.get("unset"):
            assert act.default is None
        elif isinstance(default, dict):  # KEY=VALUE, repeatable: collected as a list, the field gets the dict
            assert isinstance(act, argparse._AppendAction) and act.default == [] and act.metavar == "KEY=VALUE"
        else:
            assert act.default == default
        if default not in (None, (), {}, "") and not isinstance(default, bool):
            shown = " ".join(formatter._expand_help(act).split())
            assert f"default {default}" in shown, (f.name, shown)  # the field's default, not a copy of it
            assert f"default {default}" in text


@pytest.mark.parametrize("command", ["collect", "eval"])
def test_every_flag_of_today_keeps_its_spelling(command):
    spelled = {s for a in options(command).values() for s in a.option_strings}
    assert spelled == TODAY[command] | ({"--scene-source"} if command == "eval" else set())


def test_renamed_flags_fill_their_fields():
    parse = subparser("collect").parse_args
    cfg = flags.from_namespace(CollectConfig, parse(["--live-view"]))
    assert cfg.live_view == 8765 and cfg.progress is True and cfg.ray_num_cpus == 1.0
    cfg = flags.from_namespace(CollectConfig, parse(["--live-view", "9001", "--no-progress",
                                                     "--ray-cpus-per-actor", "0.25"]))
    assert (cfg.live_view, cfg.progress, cfg.ray_num_cpus) == (9001, False, 0.25)
    assert flags.from_namespace(CollectConfig, parse([])) == CollectConfig()
    ev = flags.from_namespace(EvalConfig, subparser("eval").parse_args(["--view", "1,2", "--policy-option", "top_k=5"]))
    assert ev.views == ("1", "2") and ev.policy_options == {"top_k": 5}
    assert subparser("eval").parse_args([]).out is None  # `eval report` writes beside its first run
    assert flags.from_namespace(EvalConfig, subparser("eval").parse_args([])) == EvalConfig()
    with pytest.raises(ConfigError, match="--teacher-option takes KEY=VALUE, not 'oops'"):
        flags.from_namespace(CollectConfig, parse(["--teacher-option", "oops"]))
    with pytest.raises(SystemExit):  # a mode outside its Literal is argparse's usage error (exit 2)
        parse(["--teacher", "gpt-9"])


# Per field: the arguments that set it to something other than its default, and the value the field then holds.
ROUND_TRIP = {
    "collect": {
        "task": (["--task", "lift_can"], "lift_can"),
        "episodes": (["--episodes", "7"], 7),
        "out": (["--out", "somewhere/ds"], Path("somewhere/ds")),
        "teacher": (["--teacher", "openai"], "openai"),
        "teacher_url": (["--teacher-url", "http://h:1/v1"], "http://h:1/v1"),
        "teacher_model": (["--teacher-model", "qwen"], "qwen"),
        "teacher_options": (["--teacher-option", "temperature=0.2", "--teacher-option", 'stop=["x"]',
                             "--teacher-option", "name=q"], {"temperature": 0.2, "stop": ["x"], "name": "q"}),
        "annotator": (["--annotator", "replay"], "replay"),
        "hints": (["--hints", "h.json"], Path("h.json")),
        "seed": (["--seed", "11"], 11),
        "max_rounds": (["--max-rounds", "4"], 4),
        "keep_failed": (["--keep-failed"], True),
        "min_hints": (["--min-hints", "2"], 2),
        "teacher_noise": (["--teacher-noise", "0.3"], 0.3),
        "scene_source": (["--scene-source", "mesh"], "mesh"),
        "view": (["--view", "2"], "2"),
        "variant": (["--variant", "simpler"], "simpler"),
        "image_size": (["--image-size", "128"], 128),
        "image_format": (["--image-format", "png"], "png"),
        "progress": (["--no-progress"], False),
        "workers": (["--workers", "3"], 3),
        "live_view": (["--live-view", "9000"], 9000),
        "representation": (["--representation", "euler"], "euler"),
        "end_on_parse_error": (["--end-on-parse-error"], True),
        "executor": (["--executor", "ray"], "ray"),
        "ray_address": (["--ray-address", "auto"], "auto"),
        "ray_num_cpus": (["--ray-cpus-per-actor", "0.5"], 0.5),
        "transfer": (["--transfer"], True),
        "fold_rewrite": (["--fold-rewrite"], True),
        "rewrite_url": (["--rewrite-url", "http://h:3/v1"], "http://h:3/v1"),
        "rewrite_model": (["--rewrite-model", "small"], "small"),
    },
    "eval": {
        "out": (["--out", "runs/a"], Path("runs/a")),
        "policy": (["--policy", "hf"], "hf"),
        "policy_url": (["--policy-url", "http://h:2/v1"], "http://h:2/v1"),
        "policy_model": (["--policy-model", "ckpt"], "ckpt"),
        "policy_options": (["--policy-option", "max_tokens=64"], {"max_tokens": 64}),
        "tasks": (["--tasks", "metaworld"], "metaworld"),
        "episodes": (["--episodes", "3"], 3),
        "views": (["--view", "1,2"], ("1", "2")),
        "seed": (["--seed", "5"], 5),
        "max_rounds": (["--max-rounds", "6"], 6),
        "workers": (["--workers", "2"], 2),
        "representation": (["--representation", "euler"], "euler"),
        "image_size": (["--image-size", "64"], 64),
        "scene_source": (["--scene-source", "mesh"], "mesh"),
        "progress": (["--no-progress"], False),
    },
}


@pytest.mark.parametrize("command", ["collect", "eval"])
def test_every_flag_round_trips_into_its_field(command):
    cls, cases = CONFIGS[command], ROUND_TRIP[command]
    assert set(cases) == {f.name for f in fields(cls)}  # a new field needs its case here
    default = cls()
    for name, (argv, value) in cases.items():
        assert getattr(default, name) != value, name
        cfg = flags.from_namespace(cls, subparser(command).parse_args(argv))
        assert getattr(cfg, name) == value, name
        assert cfg == cls(**{name: value}), name  # that flag moved that field alone
    everything = [a for argv, _ in cases.values() for a in argv]
    assert flags.from_namespace(cls, subparser(command).parse_args(everything)) == cls(
        **{name: value for name, (_, value) in cases.items()})


def test_the_modes_are_the_registries():
    from rmdata.collect.annotators.registry import ANNOTATORS
    from rmdata.collect.teachers.openai import IMAGE_FORMATS
    from rmdata.collect.teachers.registry import TEACHERS
    from rmdata.dialogue.representation import REPRESENTATIONS

    assert get_args(TeacherName) == tuple(TEACHERS)
    assert get_args(AnnotatorName) == tuple(ANNOTATORS)
    assert get_args(RepresentationName) == tuple(REPRESENTATIONS)
    assert get_args(ImageFormat) == IMAGE_FORMATS
    assert get_type_hints(EvalConfig)["policy"] == TeacherName  # a policy is a teacher without an annotator


BAD = dict(task="fly_to_moon", episodes=0, max_rounds=0, teacher_noise=1.5, teacher="gpt-9", annotator="robot",
           image_size=8, workers=0, executor="slurm", scene_source="lidar", transfer=True, ray_num_cpus=0.0,
           live_view=70000, teacher_options={"model": "m"})
NEEDLES = ["unknown task 'fly_to_moon'", "--episodes must be at least 1", "--max-rounds must be at least 1",
           "--teacher-noise must be between 0 and 1", "unknown teacher 'gpt-9'", "unknown annotator 'robot'",
           "--image-size must be between 32 and 2048", "--workers must be between 1 and 64",
           "unknown executor 'slurm'", "unknown scene source 'lidar'", "--transfer and --ray-address are for",
           "--ray-cpus-per-actor must be positive", "--live-view shows the rounds to a person",
           "--live-view 70000: a port is between 0 and 65535", "--teacher-option cannot set 'model'"]


def test_a_config_reports_every_problem_at_once(tmp_path: Path):
    cfg = CollectConfig(out=tmp_path / "ds", progress=False, **BAD)
    found = cfg.problems()
    assert len(found) == len(NEEDLES)
    for needle in NEEDLES:
        assert sum(needle in p for p in found) == 1, needle
    with pytest.raises(ConfigError) as err:
        validate_config(cfg)
    message = str(err.value)
    assert message.startswith(f"{len(NEEDLES)} problems: ") and "\n" not in message
    assert all(needle in message for needle in NEEDLES)
    with pytest.raises(ConfigError) as again:  # run_collect checks before it touches anything
        run_collect(cfg, sim=FakeStackSim())
    assert str(again.value) == message and not (tmp_path / "ds").exists()
    assert CollectConfig().problems() == []
    with pytest.raises(ConfigError, match=r"^--episodes must be at least 1$"):  # one problem: just its sentence
        validate_config(CollectConfig(episodes=0))


def test_the_cli_prints_every_problem_in_one_line(tmp_path: Path, capsys):
    code = main(["collect", "--out", str(tmp_path / "ds"), "--episodes", "0", "--max-rounds", "0", "--task", "nope",
                 "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert err.startswith("rmdata collect: error: 3 problems: ")
    assert all(n in err for n in ("--episodes", "--max-rounds", "unknown task 'nope'"))


def test_an_eval_config_reports_every_problem_at_once(tmp_path: Path):
    cfg = EvalConfig(out=tmp_path / "run", policy="gpt", episodes=0, max_rounds=0, workers=99, image_size=4,
                     representation="quaternion", scene_source="lidar", tasks="lift_can,nowhere,elsewhere",
                     policy_options={"model": "m", "temperature": 0})
    needles = ["unknown policy 'gpt'", "--episodes must be at least 1", "--max-rounds must be at least 1",
               "--workers must be between 1 and 64", "--image-size must be between", "unknown representation",
               "unknown scene source", "unknown task 'nowhere'", "unknown task 'elsewhere'",
               "--policy-option cannot set 'model'"]
    found = cfg.problems()
    assert len(found) == len(needles) and all(any(n in p for p in found) for n in needles), found
    with pytest.raises(ConfigError) as err:
        run_eval(cfg)
    assert str(err.value).startswith(f"{len(needles)} problems: ") and not (tmp_path / "run").exists()
    assert EvalConfig(tasks="mw_stack", views=("7",)).problems() == ["no chosen task has view '7'; see `rmdata tasks`"]
    assert EvalConfig().problems() == []


def test_the_plan_is_made_once_and_the_executor_checks_nothing_again(tmp_path: Path, monkeypatch):
    calls = {"check_writable": 0, "problems": 0}
    real_check, real_problems = collect_config.check_writable, CollectConfig.problems

    def counting_check(out):
        calls["check_writable"] += 1
        return real_check(out)

    def counting_problems(self, **kw):
        calls["problems"] += 1
        return real_problems(self, **kw)

    monkeypatch.setattr(collect_config, "check_writable", counting_check)
    monkeypatch.setattr(CollectConfig, "problems", counting_problems)
    s = run_collect(CollectConfig(episodes=2, out=tmp_path / "ds", max_rounds=6, progress=False), sim=FakeStackSim())
    assert s.attempted == 2 and calls == {"check_writable": 1, "problems": 1}


def test_a_plan_is_a_frozen_copy_that_crosses_processes(tmp_path: Path):
    cfg = CollectConfig(task="mw_stack", view="2", out=tmp_path / "ds")
    plan = CollectPlan.make(cfg)
    cfg.seed = 99  # the caller's next run: the plan keeps what was checked
    assert plan.cfg.seed == 0 and plan.entry.name == "mw_stack" and plan.out.is_dir()
    with pytest.raises(AttributeError):
        plan.out = tmp_path  # type: ignore[misc]
    back = pickle.loads(pickle.dumps(plan))  # a spawned worker's copy: the task's factory is found by name
    assert back.cfg == plan.cfg and back.entry is plan.entry and back.out == plan.out
    assert plan.derive(workers=3).cfg.workers == 3 and plan.derive(out=tmp_path / "x").out == tmp_path / "x"


def test_teacher_options_parse_json_values_else_strings():
    assert flags.parse_key_values(["temperature=0.2", "top_k=20", 'stop=["</answer>"]', "name=qwen",
                                   "send_seed=true"], "--teacher-option") == {
        "temperature": 0.2, "top_k": 20, "stop": ["</answer>"], "name": "qwen", "send_seed": True}
    for bad in (["temperature"], ["=1"]):
        with pytest.raises(ConfigError):
            flags.parse_key_values(bad, "--teacher-option")
    for own in (["seed=3"], ["model=x"]):  # a key with a flag of its own: refused by the config's check
        with pytest.raises(ConfigError, match="has its own flag"):
            validate_config(CollectConfig(teacher_options=flags.parse_key_values(own, "--teacher-option")))
