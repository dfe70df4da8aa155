"""Options as dataclasses (services/options.py): one definition gives the flags, their defaults and help,
the parsed value and the command line that gives it back; a bad value is named."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
from dataclasses import dataclass
from pathlib import Path

import pytest

from deploy.up import UpOptions, service_arguments
from services.agent.main import AgentOptions
from services.environment.main import EnvironmentOptions
from services.learner.main import LearnerOptions
from services.options import add_options, endpoints, from_namespace, option, parse_options, to_argv


@dataclass(frozen=True)
class Toy:
    name: str = option(None, "a positional", positional=True)
    count: int = option(3, "how many")
    ratio: float | None = option(None, "a share")
    path: Path | None = option(None, "a file")
    fast: bool = option(False, "a switch")
    mode: str = option("a", "one of two", choices=("a", "b"))
    set: list[str] = option((), "repeatable", repeat=True)
    on: str | None = option(None, "a value that may be left out", bare="here")

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ValueError(f"--count must be >= 0, got {self.count}")


def test_the_fields_are_the_flags_with_their_types_and_defaults():
    opts = parse_options(Toy, ["x", "--count", "5", "--ratio", "0.5", "--path", "f", "--fast", "--set", "a=1",
                               "--set", "b=2"], "toy", "")  # fmt: skip
    assert opts == Toy("x", 5, 0.5, Path("f"), True, "a", ["a=1", "b=2"])
    assert parse_options(Toy, ["y"], "toy", "") == Toy("y")


def test_a_flag_with_a_bare_value_takes_it_when_given_alone_and_any_value_after_it():
    assert parse_options(Toy, ["x", "--on"], "toy", "").on == "here"
    assert parse_options(Toy, ["x", "--on", "there"], "toy", "").on == "there"
    assert parse_options(Toy, ["x", "--on", "--fast"], "toy", "") == Toy("x", fast=True, on="here")
    assert parse_options(Toy, ["x"], "toy", "").on is None


def test_the_help_shows_each_default_once(capsys):
    parser = argparse.ArgumentParser(prog="toy")
    add_options(parser, Toy)
    text = " ".join(parser.format_help().split())
    assert "how many (default: 3)" in text and "one of two (default: a)" in text
    assert "a switch (default" not in text and "a share (default" not in text  # nothing to show


def test_a_bad_value_is_one_usage_line_naming_the_flag(capsys):
    for argv, named in ((["x", "--count", "-1"], "--count must be >= 0, got -1"), (["x", "--mode", "c"], "--mode")):
        with pytest.raises(SystemExit) as stopped:
            parse_options(Toy, argv, "toy", "")
        assert stopped.value.code == 2 and named in capsys.readouterr().err


def test_to_argv_gives_only_what_differs_and_parses_back_to_the_same_options():
    opts = Toy("x", count=4, fast=True, set=["k=v"])
    argv = to_argv(opts)
    assert argv == ["x", "--count", "4", "--fast", "--set", "k=v"]
    assert parse_options(Toy, argv, "toy", "") == opts
    assert to_argv(Toy("x")) == ["x"]


@pytest.mark.parametrize("cls", [AgentOptions, EnvironmentOptions, LearnerOptions, UpOptions])
def test_every_service_option_round_trips_through_its_command_line(cls):
    assert parse_options(cls, to_argv(cls()), "s", "") == cls()
    parser = argparse.ArgumentParser()
    add_options(parser, cls)
    assert from_namespace(cls, parser.parse_args([])) == cls()


def test_sarl_up_hands_each_service_only_what_it_changes(tmp_path):
    args = service_arguments(UpOptions(episodes=4, sync=True, teleop=True, reward="exit", family="rescue"), tmp_path)
    assert args["agent"] == ["--episodes", "4", "--wait", "--sync", "--state-dir", str(tmp_path)]
    assert args["learner"] == ["--checkpoint-dir", str(tmp_path / "learner")]  # pg-ella is the learner's default
    assert args["environment"] == ["--mode", "realtime", "--reward", "exit"]
    assert args["world_control"] == ["--family", "rescue"]
    assert parse_options(AgentOptions, args["agent"], "a", "").episodes == 4
    assert service_arguments(UpOptions(), tmp_path)["environment"] == []
    if importlib.util.find_spec("rclpy") is not None:  # the ros2 extra (without it, --backend ros2 is refused)
        ros = service_arguments(UpOptions(backend="ros2", ros2=True, robots="tb0,tb1"), tmp_path)
        assert ros["environment"] == ["--backend", "ros2"] and ros["ros2_bridge/tb0"] == ["--clock"]
        assert "ros2_bridge/tb1" not in ros  # /clock is the first robot's alone


def test_the_checks_of_the_service_options_name_the_flag(tmp_path):
    with pytest.raises(ValueError, match="--step-timeout must be > 0"):
        AgentOptions(step_timeout=0)
    with pytest.raises(ValueError, match="physics_hz"):
        EnvironmentOptions(physics_hz=245)
    with pytest.raises(ValueError, match=r"--set 'nope': expected algorithm\.key=value"):
        LearnerOptions(set=["nope"])
    with pytest.raises(ValueError, match="--secrets needs --secure"):
        UpOptions(secrets=tmp_path)
    assert dataclasses.replace(LearnerOptions(), set=["enac.epsilon=0.2"]).factories()["enac"]["config"].epsilon == 0.2


def test_endpoints_split_a_comma_list():
    assert endpoints("tcp/a:1, tcp/b:2,") == ("tcp/a:1", "tcp/b:2") and endpoints(None) is None


def test_an_experiment_on_ray_is_resumed_on_ray():
    from sarl.experiments.launch import ExperimentOptions

    local = ExperimentOptions("family", out=Path("o"), ray="local")
    assert local.resume_command(Path("o")) == "sarl experiment family --out o --resume --ray"
    joined = ExperimentOptions("family", out=Path("o"), ray="head:6379")
    assert joined.resume_command(Path("o")).endswith(" --ray head:6379")
    with pytest.raises(ValueError, match="--ray runs in-process chains"):
        ExperimentOptions("lifelong", ray="local", over_services=True)
