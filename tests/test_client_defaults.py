"""Where a client command's rig id, endpoint and credentials come from: the command
line, else the environment (RIG_ID, RIG_ZENOH_CONNECT, RIG_ZENOH_USER / _PASSWORD),
else the [zenoh] section of --config (the shipped config/rig.toml when none is named):
no value of the file's is repeated in code."""

from __future__ import annotations

import re
from types import SimpleNamespace

from rig.cli import build_parser
from rig.cli.client import _client_endpoint, apply_client_defaults
from rig.config import DEFAULT_CONFIG_PATH, load_config


def a_config(tmp_path, rig_id="bench2", listen='["tcp/127.0.0.1:7611"]', user="", password=""):
    text = DEFAULT_CONFIG_PATH.read_text()
    text = re.sub(r'(?m)^rig_id = "tvc"', f'rig_id = "{rig_id}"', text)
    text = re.sub(r"(?m)^listen = \[.*?\]", f"listen = {listen}", text)
    text = re.sub(r'(?m)^user = ""', f'user = "{user}"', text)
    text = re.sub(r'(?m)^password = ""', f'password = "{password}"', text)
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


def resolved(argv, environ):
    args = build_parser().parse_args(argv)
    assert apply_client_defaults(args, environ) is None
    return args


def test_the_config_then_the_environment_then_the_command_line(tmp_path):
    config = str(a_config(tmp_path))
    args = resolved(["status", "--config", config], {})
    assert (args.rig_id, args.zenoh_connect) == ("bench2", "tcp/127.0.0.1:7611")
    environ = {"RIG_ID": "envrig", "RIG_ZENOH_CONNECT": "tcp/127.0.0.1:7612"}
    args = resolved(["arm", "--config", config], environ)
    assert (args.rig_id, args.zenoh_connect) == ("envrig", "tcp/127.0.0.1:7612")
    argv = ["record", "--out", "x.mcap", "--config", config, "--rig-id", "cli"]
    args = resolved([*argv, "--zenoh-connect", "tcp/127.0.0.1:7613"], environ)
    assert (args.rig_id, args.zenoh_connect) == ("cli", "tcp/127.0.0.1:7613")


def test_without_a_config_the_shipped_ones_values_and_no_other(tmp_path, monkeypatch):
    """No --config: the shipped config/rig.toml's [zenoh] gives the rig id and the
    endpoint; with no such file there is no second, built-in set of values: the
    command says which file it could not read (the config file is the one source)."""
    shipped = load_config(DEFAULT_CONFIG_PATH).zenoh
    args = resolved(["status"], {})
    assert args.config == DEFAULT_CONFIG_PATH
    assert (args.rig_id, args.zenoh_connect) == (
        shipped.rig_id,
        shipped.listen[0].replace("/0.0.0.0:", "/127.0.0.1:"),
    )
    missing = tmp_path / "none.toml"
    monkeypatch.setattr("rig.config.DEFAULT_CONFIG_PATH", missing)
    args = build_parser().parse_args(["status"])
    problem = apply_client_defaults(args, {})
    assert problem is not None and problem.startswith("invalid configuration ")
    assert str(missing) in problem


def test_a_config_with_no_endpoint_asks_for_one(tmp_path):
    """[zenoh] with neither listen nor connect: nothing to reach; said, with the way out."""
    config = str(a_config(tmp_path, listen="[]"))
    args = build_parser().parse_args(["status", "--config", config])
    problem = apply_client_defaults(args, {})
    assert problem is not None and "--zenoh-connect" in problem and config in problem
    args = build_parser().parse_args(
        ["status", "--config", config, "--zenoh-connect", "tcp/127.0.0.1:1"]
    )
    assert apply_client_defaults(args, {}) is None


def test_the_configs_credentials_unless_the_environment_or_the_command_line_has_them(
    tmp_path,
):
    config = str(a_config(tmp_path, user="op", password="secret"))
    args = resolved(["status", "--config", config], {})
    assert (args.user, args.password) == ("op", "secret")
    args = resolved(["status", "--config", config], {"RIG_ZENOH_USER": "other"})
    assert (args.user, args.password) == (None, None)  # left to the environment
    args = resolved(["status", "--config", config, "--user", "me", "--password", "pw"], {})
    assert (args.user, args.password) == ("me", "pw")


def test_a_broken_or_missing_config_is_one_line_naming_it(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[zenoh\n")
    for path in (bad, tmp_path / "missing.toml"):
        args = build_parser().parse_args(["status", "--config", str(path)])
        problem = apply_client_defaults(args, {})
        assert problem is not None and problem.startswith("invalid configuration ")
        assert str(path) in problem


def test_a_controller_listening_on_every_address_is_reached_on_loopback():
    for listen, expected in (
        ("tcp/0.0.0.0:7611", "tcp/127.0.0.1:7611"),
        ("tcp/[::]:7611", "tcp/[::1]:7611"),
    ):
        zenoh = SimpleNamespace(listen=(listen,), connect=())
        assert _client_endpoint(zenoh) == expected
    assert _client_endpoint(SimpleNamespace(listen=(), connect=("tcp/10.0.0.2:7447",))) == (
        "tcp/10.0.0.2:7447"
    )
    assert _client_endpoint(SimpleNamespace(listen=(), connect=())) is None
