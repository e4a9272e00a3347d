"""Configuration: the shipped file loads, and every kind of error names key, value and
what was expected."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from rig.cli import main
from rig.config import (
    DEFAULT_CONFIG_PATH,
    CommandsConfig,
    ConfigError,
    RigConfig,
    endpoint_is_loopback,
    load_config,
    parse_config,
)

SHIPPED = DEFAULT_CONFIG_PATH.read_text()


def edited(pattern: str, replacement: str) -> str:
    text, count = re.subn(pattern, replacement, SHIPPED, count=1, flags=re.MULTILINE)
    assert count == 1, f"pattern {pattern!r} not in the shipped config"
    return text


def errors_of(text: str) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(text, source="test.toml")
    return [str(issue) for issue in info.value.issues]


def test_shipped_config_holds_table_1(config: RigConfig):
    assert config.platform.cm_distance_m == 202.2e-3
    assert config.platform.mass_kg == 2.195
    assert config.platform.inertia_transverse_kg_m2 == 1.025e-1
    assert config.platform.inertia_axial_kg_m2 == 6.708e-1
    assert config.load.cm_distance_m == 260.9e-3
    assert config.load.mass_kg == 0.5
    assert config.load.inertia_transverse_kg_m2 == 4.1e-3
    assert config.load.inertia_axial_kg_m2 == 6.5e-3
    assert config.paper.simulation1.force_1_n == 18.0
    assert config.paper.simulation1.force_2_n == 15.0
    assert config.actuators.damping_n_s_per_m == 100.0
    assert config.environment.gravity_m_s2 == (0.0, 0.0, -9.81)
    assert config.actuators.platform_joint_1_m == (-0.065, 0.0, 0.2079)
    assert config.actuators.base_joint_1_m == (-0.135, 0.0, -0.030)
    assert config.actuators.platform_joint_2_m == (0.0, -0.065, 0.2079)
    assert config.actuators.base_joint_2_m == (0.0, -0.135, -0.030)
    assert (config.actuators.stroke_min_m, config.actuators.stroke_max_m) == (0.198, 0.298)


def test_config_is_frozen(config: RigConfig):
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.platform.mass_kg = 3.0  # type: ignore[misc]


def test_missing_key():
    errors = errors_of(edited(r"^mass_kg = 2\.195.*$", ""))
    assert errors == [
        "platform.mass_kg: missing (required, no default); expected a positive number (kg)"
    ]


def test_missing_section():
    text = edited(r"^\[environment\]\ngravity_m_s2 = .*$", "")
    assert errors_of(text) == ["environment: missing (required, no default); expected a table"]


def test_wrong_type():
    errors = errors_of(edited(r"^mass_kg = 2\.195", 'mass_kg = "2.195"'))
    assert errors == ["platform.mass_kg = '2.195': expected a positive number (kg), got a string"]


def test_wrong_vector_length():
    errors = errors_of(edited(r"^gravity_m_s2 = .*$", "gravity_m_s2 = [0.0, -9.81]"))
    assert errors == [
        "environment.gravity_m_s2 = [0.0, -9.81]: expected a list of 3 numbers (m/s^2), got a list of 2"
    ]


def test_boolean_is_not_a_number():
    errors = errors_of(edited(r"^damping_n_s_per_m = 100\.0", "damping_n_s_per_m = true"))
    assert errors == [
        "actuators.damping_n_s_per_m = true: expected a number >= 0 (N*s/m), got a boolean"
    ]


def test_unknown_key_is_an_error_with_a_suggestion():
    errors = errors_of(edited(r"^mass_kg = 0\.5", "mass_kg = 0.5\nmas_kg = 0.5"))
    assert len(errors) == 1
    assert errors[0].startswith("load.mas_kg = 0.5: unknown key; expected one of cm_distance_m, ")
    assert "(did you mean 'mass_kg'?)" in errors[0]


def test_unknown_section_is_an_error():
    errors = errors_of(SHIPPED + "\n[hydraulic]\nsupply_pa = 1e7\n")
    assert len(errors) == 1 and errors[0].startswith(
        "hydraulic = {...}: unknown key; expected one of platform, "
    )


@pytest.mark.parametrize(
    ("pattern", "replacement", "expected"),
    [
        (
            r"^mass_kg = 2\.195",
            "mass_kg = 0.0",
            "platform.mass_kg = 0.0: expected a positive number (kg)",
        ),
        (
            r"^mass_kg = 0\.5",
            "mass_kg = -0.5",
            "load.mass_kg = -0.5: expected a positive number (kg)",
        ),
        (
            r"^cm_distance_m = 0\.2022",
            "cm_distance_m = -0.2022",
            "platform.cm_distance_m = -0.2022: expected a positive number (m)",
        ),
        (
            r"^stroke_min_m = 0\.198",
            "stroke_min_m = 0",
            "actuators.stroke_min_m = 0: expected a positive number (m)",
        ),
        (
            r"^inertia_axial_kg_m2 = 6\.5e-3",
            "inertia_axial_kg_m2 = 0.0",
            "load.inertia_axial_kg_m2 = 0.0: expected a positive number (kg*m^2)",
        ),
        (
            r"^inertia_transverse_kg_m2 = 0\.1025",
            "inertia_transverse_kg_m2 = -1e-3",
            "platform.inertia_transverse_kg_m2 = -0.001: expected a positive number (kg*m^2)",
        ),
        (
            r"^theta_deg = 80\.0",
            "theta_deg = 95.0",
            "paper.simulation2.theta_deg = 95.0: expected a number strictly between 0.0 and 90.0 (deg)",
        ),
        (
            r"^samples = 3601",
            "samples = 1.5",
            "paper.simulation2.samples = 1.5: expected an integer >= 2, got a number",
        ),
        (
            r"^stroke_max_m = 0\.298",
            "stroke_max_m = 0.150",
            "actuators.stroke_max_m = 0.15: expected a length greater than stroke_min_m = 0.198",
        ),
    ],
)
def test_out_of_range_values(pattern, replacement, expected):
    assert errors_of(edited(pattern, replacement)) == [expected]


def test_non_finite_number_is_rejected():
    errors = errors_of(edited(r"^force_1_n = 18\.0", "force_1_n = nan"))
    assert errors == [
        "paper.simulation1.force_1_n = nan: expected a number (N), got a non-finite number"
    ]


def test_every_error_is_reported_at_once():
    text = edited(r"^mass_kg = 2\.195", "mass_kg = -1.0")
    text = text.replace("damping_n_s_per_m = 100.0", "damping_n_s_per_m = 'lots'")
    text = text.replace("samples = 3601", "samples = 3601\nsample = 3")
    errors = errors_of(text)
    assert len(errors) == 3
    assert any(e.startswith("platform.mass_kg") for e in errors)
    assert any(e.startswith("actuators.damping_n_s_per_m") for e in errors)
    assert any(e.startswith("paper.simulation2.sample =") for e in errors)


def test_syntax_error_names_the_file_and_line():
    with pytest.raises(ConfigError) as info:
        parse_config("[platform\nmass_kg = 1", source="broken.toml")
    message = str(info.value)
    assert message.startswith("broken.toml: 1 error(s)")
    assert "(syntax)" in message and "line 1" in message


def test_unreadable_file(tmp_path: Path):
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path / "absent.toml")
    assert "absent.toml" in str(info.value) and "a readable file" in str(info.value)


def test_notes_flag_the_impossible_platform_inertia(config: RigConfig):
    notes = config.notes()
    assert len(notes) == 1 and notes[0].startswith("platform.inertia_axial_kg_m2 = 0.6708 exceeds")


def test_check_config_command(tmp_path: Path, capsys):
    assert main(["check-config"]) == 0
    out = capsys.readouterr().out
    assert "OK" in out and "d1 = 247.98 mm" in out and "note: platform.inertia_axial" in out

    bad = tmp_path / "bad.toml"
    bad.write_text(edited(r"^mass_kg = 2\.195", "mass_kg = -2.195"))
    assert main(["check-config", str(bad)]) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "platform.mass_kg = -2.195: expected a positive number (kg)" in err


def test_check_config_says_when_the_schedule_does_not_fit_the_bus(tmp_path: Path, capsys):
    """At 2 kHz the rig's frames need more than 1 Mbit/s: legal (the simulator has no
    bandwidth), but check-config says so with both keys; a bitrate of 2 Mbit/s fits."""
    from rig.busload import schedule_note
    from rig.config import load_config

    shipped = load_config(DEFAULT_CONFIG_PATH)
    assert schedule_note(shipped) is None  # 1 kHz fits 1 Mbit/s
    fast = dataclasses.replace(
        shipped, controller=dataclasses.replace(shipped.controller, rate_hz=2000.0)
    )
    note = schedule_note(fast)
    assert note is not None
    assert note.startswith("controller.rate_hz = 2000: the rig's frames need")
    assert "of bus.bitrate_bit_s = 1 Mbit/s" in note
    low, high = (int(x) for x in re.search(r"need (\d+)-(\d+) %", note).groups())
    assert 100 < low < high  # no stuffing already more than the bus
    wide = dataclasses.replace(fast, bus=dataclasses.replace(fast.bus, bitrate_bit_s=2e6))
    assert schedule_note(wide) is None

    path = tmp_path / "fast.toml"
    path.write_text(edited(r"^rate_hz = 1000", "rate_hz = 2000"))
    assert main(["check-config", str(path)]) == 0
    assert "note: controller.rate_hz = 2000: the rig's frames need" in capsys.readouterr().out


# --- the service's sections: [safety], [zenoh], [recorder] ----------------------------


def test_zenoh_endpoints_are_a_list_of_endpoints():
    errors = errors_of(
        edited(r'^listen = \["tcp/127.0.0.1:7447"\]', 'listen = "tcp/127.0.0.1:7447"')
    )
    assert errors == [
        "zenoh.listen = 'tcp/127.0.0.1:7447': expected a list of zenoh endpoints like"
        " 'tcp/127.0.0.1:7447' (zenoh endpoints), got a string"
    ]
    errors = errors_of(edited(r'^listen = \["tcp/127.0.0.1:7447"\]', 'listen = ["127.0.0.1:7447"]'))
    assert len(errors) == 1 and errors[0].startswith("zenoh.listen = ['127.0.0.1:7447']: expected")


def test_rig_id_must_be_one_key_chunk():
    errors = errors_of(edited(r'^rig_id = "tvc"', 'rig_id = "tvc/2"'))
    assert len(errors) == 1 and errors[0].startswith("zenoh.rig_id = 'tvc/2': expected a non-empty")


def test_operators_need_a_dictionary_file():
    errors = errors_of(edited(r"^operators = \[\]", 'operators = ["operator"]'))
    assert errors == [
        "zenoh.operators = ['operator']: expected a dictionary_file too:"
        " operators are authenticated users"
    ]


def test_safety_limits_are_checked():
    errors = errors_of(edited(r"^e2e_error_limit = 20", "e2e_error_limit = 0"))
    assert errors == ["safety.e2e_error_limit = 0: expected an integer >= 1"]
    errors = errors_of(
        edited(r"^max_following_error_rad = 0.06", "max_following_error_rad = 0.001")
    )
    assert errors == [
        "safety.max_following_error_rad = 0.001: expected a number >= min_following_error_rad = 0.01"
    ]


def test_the_safety_section_reaches_the_supervisor(config: RigConfig):
    from controller.safety import SafetyConfig

    cfg = SafetyConfig.from_rig(config)
    assert cfg.transducer_timeout_s == config.safety.transducer_timeout_s == 0.015
    assert cfg.e2e_error_limit == 20 and cfg.stroke_max_m == config.actuators.stroke_max_m


def test_config_to_mapping_reads_back_equal(config) -> None:
    """What the replay journal keeps of a run's configuration: plain JSON, read back to
    an equal RigConfig (enums by value, tuples as lists)."""
    import json

    from rig.config import config_from_mapping, config_to_mapping

    text = json.dumps(config_to_mapping(config), allow_nan=False)
    assert config_from_mapping(json.loads(text), "journal") == config


def test_config_hash_names_a_configuration_and_keeps_its_secret(config) -> None:
    """The hash flight records and journals carry: SHA-256 hex of the canonical
    tables; the same for the same configuration however written out (key order, a
    journal's copy), another for any changed value; the password never part of it."""
    import hashlib
    import json

    from rig.config import REDACTED, config_from_mapping, config_hash, config_to_mapping

    digest = config_hash(config)
    assert re.fullmatch(r"[0-9a-f]{64}", digest)
    assert config_hash(parse_config(SHIPPED)) == digest  # loaded again
    mapping = config_to_mapping(config)
    shuffled = json.loads(json.dumps(dict(reversed(list(mapping.items())))))
    assert config_hash(shuffled) == digest  # key order, a copy through JSON
    canonical = json.dumps(mapping, sort_keys=True, separators=(",", ":"))
    assert digest == hashlib.sha256(canonical.encode()).hexdigest()  # no password set
    changed = parse_config(edited(r"^rate_hz = 1000", "rate_hz = 999"))
    assert config_hash(changed) != digest

    def with_password(password: str) -> RigConfig:
        zenoh = {**mapping["zenoh"], "user": "op", "password": password}
        return config_from_mapping({**mapping, "zenoh": zenoh}, "test")

    one, other = with_password("s3cret"), with_password("another")
    assert config_hash(one) == config_hash(other) != digest  # a password is set: said
    assert config_to_mapping(one)["zenoh"]["password"] == "s3cret"  # the config keeps it
    redacted = {**config_to_mapping(one), "zenoh": {**config_to_mapping(one)["zenoh"],
                                                    "password": REDACTED}}  # fmt: skip
    assert config_hash(redacted) == config_hash(one)  # as a journal's header has it


# --- keys added for issue 11 (bus errors, foreign commanders, commands, TLS) -----------


def issues_of(text: str) -> list:
    with pytest.raises(ConfigError) as info:
        parse_config(text, source="test.toml")
    return info.value.issues


def test_shipped_config_holds_the_hardening_keys(config: RigConfig):
    assert (config.safety.bus_error_limit, config.safety.bus_error_window_s) == (20, 0.1)
    assert config.safety.foreign_frame_hold_s == 1.0
    assert config.commands == CommandsConfig(
        max_program_items=10000,
        max_payload_bytes=1048576,
        max_per_cycle=4,
        rate_per_session_hz=20.0,
        burst_per_session=20,
    )
    assert config.valve_nodes.fail_safe_spool_off_null_allowed is False
    assert (
        config.zenoh.tls_certificate_file,
        config.zenoh.tls_private_key_file,
        config.zenoh.tls_root_ca_file,
    ) == ("", "", "")


def test_shipped_config_loads_without_issues(config: RigConfig):
    assert parse_config(SHIPPED) == config
    assert not any(note.startswith("zenoh.") for note in config.notes())


@pytest.mark.parametrize(
    ("pattern", "replacement", "expected"),
    [
        (
            r"^bus_error_limit = 20",
            "bus_error_limit = 0",
            "safety.bus_error_limit = 0: expected an integer >= 1",
        ),
        (
            r"^bus_error_limit = 20",
            "bus_error_limit = 2.5",
            "safety.bus_error_limit = 2.5: expected an integer >= 1, got a number",
        ),
        (
            r"^bus_error_window_s = 0\.1",
            "bus_error_window_s = 0.0",
            "safety.bus_error_window_s = 0.0: expected a positive number (s)",
        ),
        (
            r"^foreign_frame_hold_s = 1\.0",
            "foreign_frame_hold_s = -1.0",
            "safety.foreign_frame_hold_s = -1.0: expected a positive number (s)",
        ),
        (
            r"^max_program_items = 10000",
            "max_program_items = 0",
            "commands.max_program_items = 0: expected an integer from 1 to 1000000: a program"
            " is held in memory whole and checked item by item before it is accepted, so this"
            " bounds the memory and the time one command may take (items)",
        ),
        (
            r"^max_program_items = 10000",
            "max_program_items = 1000001",
            "commands.max_program_items = 1000001: expected an integer from 1 to 1000000: a"
            " program is held in memory whole and checked item by item before it is accepted,"
            " so this bounds the memory and the time one command may take (items)",
        ),
        (
            r"^max_payload_bytes = 1048576",
            "max_payload_bytes = 63",
            "commands.max_payload_bytes = 63: expected an integer from 64 to 67108864: every"
            " payload up to this size is read and decoded before it is judged (bytes)",
        ),
        (
            r"^max_per_cycle = 4",
            "max_per_cycle = 0",
            "commands.max_per_cycle = 0: expected an integer >= 1 (commands)",
        ),
        (
            r"^rate_per_session_hz = 20\.0",
            "rate_per_session_hz = 0.0",
            "commands.rate_per_session_hz = 0.0: expected a positive number (Hz)",
        ),
        (
            r"^rate_per_session_hz = 20\.0",
            "rate_per_session_hz = inf",
            "commands.rate_per_session_hz = inf: expected a positive number (Hz), got a non-finite number",
        ),
        (
            r"^burst_per_session = 20",
            "burst_per_session = 0",
            "commands.burst_per_session = 0: expected an integer >= 1 (commands)",
        ),
        (
            r"^fail_safe_spool_off_null_allowed = false",
            'fail_safe_spool_off_null_allowed = "no"',
            "valve_nodes.fail_safe_spool_off_null_allowed = 'no': expected true or false, got a string",
        ),
        (
            r'^tls_root_ca_file = ""',
            "tls_root_ca_file = 1",
            "zenoh.tls_root_ca_file = 1: expected a string (path to a PEM file, '' = none), got a number",
        ),
    ],
)
def test_hardening_keys_are_validated(pattern, replacement, expected):
    assert errors_of(edited(pattern, replacement)) == [expected]


def test_the_commands_section_is_required():
    text = edited(r"^\[commands\][^\[]*", "")
    assert errors_of(text) == ["commands: missing (required, no default); expected a table"]


def test_a_new_key_left_out_is_named():
    errors = errors_of(edited(r"^foreign_frame_hold_s = .*$", ""))
    assert errors == [
        "safety.foreign_frame_hold_s: missing (required, no default); expected a positive number (s)"
    ]


# --- refusals across keys -------------------------------------------------------------


def test_fail_safe_spool_off_null_is_refused():
    [issue] = issues_of(edited(r"^fail_safe_spool = 0\.0", "fail_safe_spool = 0.2"))
    assert issue.key == "valve_nodes.fail_safe_spool" and issue.value == 0.2
    assert str(issue).startswith("valve_nodes.fail_safe_spool = 0.2: expected 0.0 (null), unless")
    assert "fail_safe_spool_off_null_allowed = true" in issue.expected
    assert "drives the actuator" in issue.expected


def test_fail_safe_spool_off_null_loads_when_allowed():
    text = edited(r"^fail_safe_spool = 0\.0", "fail_safe_spool = -0.2")
    text = text.replace(
        "fail_safe_spool_off_null_allowed = false", "fail_safe_spool_off_null_allowed = true"
    )
    assert parse_config(text).valve_nodes.fail_safe_spool == -0.2


@pytest.mark.parametrize(
    ("minimum", "why"),
    [
        ("7.5e6", "could never be met"),  # above the supply, 7.0e6
        ("7.0e6", "could never be met"),  # at the supply: never strictly above it
        ("2.0e5", "never notice a lost supply"),  # at tank
        ("1.0e5", "never notice a lost supply"),  # below tank
    ],
)
def test_min_supply_pressure_must_lie_between_tank_and_supply(minimum, why):
    [issue] = issues_of(
        edited(r"^min_supply_pressure_pa = 4\.0e6", f"min_supply_pressure_pa = {minimum}")
    )
    assert issue.key == "safety.min_supply_pressure_pa" and issue.value == float(minimum)
    assert str(issue).startswith(
        f"safety.min_supply_pressure_pa = {float(minimum)}: expected a pressure strictly between"
        " hydraulics.tank_pressure_pa = 200000.0 and hydraulics.supply_pressure_pa = 7000000.0"
    )
    assert why in issue.expected


@pytest.mark.parametrize(
    "endpoint",
    ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/192.168.1.5:7447", "tcp/rig.example.com:7447"],
)
def test_a_listener_beyond_loopback_needs_authentication(endpoint):
    text = edited(r'^listen = \["tcp/127.0.0.1:7447"\]', f'listen = ["{endpoint}"]')
    [issue] = issues_of(text)
    assert issue.key == "zenoh.listen" and issue.value == endpoint
    assert str(issue).startswith(f"zenoh.listen = '{endpoint}': expected a loopback endpoint")
    assert "a listener beyond loopback needs authentication" in issue.expected
    assert "set dictionary_file and operators" in issue.expected


def test_every_listener_beyond_loopback_is_named():
    text = edited(
        r'^listen = \["tcp/127.0.0.1:7447"\]',
        'listen = ["tcp/127.0.0.1:7447", "tcp/0.0.0.0:7448", "udp/10.0.0.2:7449"]',
    )
    assert [(i.key, i.value) for i in issues_of(text)] == [
        ("zenoh.listen", "tcp/0.0.0.0:7448"),
        ("zenoh.listen", "udp/10.0.0.2:7449"),
    ]


def _authenticated(text: str, operators: str = '["operator"]') -> str:
    text = text.replace('dictionary_file = ""', 'dictionary_file = "/etc/rig/credentials.txt"')
    return text.replace("operators = []", f"operators = {operators}")


def test_an_authenticated_listener_beyond_loopback_loads_with_a_note():
    text = _authenticated(
        edited(r'^listen = \["tcp/127.0.0.1:7447"\]', 'listen = ["tcp/0.0.0.0:7447"]')
    )
    config = parse_config(text)  # the file need not exist to load (a replay elsewhere)
    [note] = [n for n in config.notes() if n.startswith("zenoh.")]
    assert note.startswith("zenoh.listen = 'tcp/0.0.0.0:7447' is reachable beyond loopback")
    assert "passwords and commands cross the network in clear text" in note


def test_everyone_authenticated_may_command_is_a_note():
    text = _authenticated(
        edited(r'^listen = \["tcp/127.0.0.1:7447"\]', 'listen = ["tcp/0.0.0.0:7447"]'), "[]"
    )
    notes = parse_config(text).notes()
    assert any(n.startswith("zenoh.operators = []: every user in dictionary_file") for n in notes)


def _with_tls(text: str, certificate: str, key: str) -> str:
    text = text.replace('tls_certificate_file = ""', f'tls_certificate_file = "{certificate}"')
    return text.replace('tls_private_key_file = ""', f'tls_private_key_file = "{key}"')


def test_a_tls_listener_needs_a_certificate_and_key():
    text = edited(r'^listen = \["tcp/127.0.0.1:7447"\]', 'listen = ["tls/127.0.0.1:7447"]')
    [issue] = issues_of(text)
    assert issue.key == "zenoh.listen" and issue.value == "tls/127.0.0.1:7447"
    assert str(issue).startswith(
        "zenoh.listen = 'tls/127.0.0.1:7447': expected tls_certificate_file and"
        " tls_private_key_file set too"
    )


def test_an_authenticated_tls_listener_loads_without_a_clear_text_note():
    text = edited(r'^listen = \["tcp/127.0.0.1:7447"\]', 'listen = ["tls/0.0.0.0:7447"]')
    config = parse_config(_with_tls(_authenticated(text), "/etc/rig/cert.pem", "/etc/rig/key.pem"))
    assert config.zenoh.tls_certificate_file == "/etc/rig/cert.pem"
    assert not any(n.startswith("zenoh.") for n in config.notes())


@pytest.mark.parametrize(
    ("certificate", "key", "missing", "other"),
    [
        ("/etc/rig/cert.pem", "", "tls_private_key_file", "tls_certificate_file"),
        ("", "/etc/rig/key.pem", "tls_certificate_file", "tls_private_key_file"),
    ],
)
def test_tls_certificate_and_key_come_together(certificate, key, missing, other):
    [issue] = issues_of(_with_tls(SHIPPED, certificate, key))
    assert issue.key == f"zenoh.{missing}" and issue.value == ""
    assert str(issue) == (
        f"zenoh.{missing} = '': expected a PEM file, since {other} is set:"
        " tls_certificate_file and tls_private_key_file are both set or both ''"
    )


def test_a_certificate_without_a_tls_listener_is_a_note():
    config = parse_config(_with_tls(SHIPPED, "/etc/rig/cert.pem", "/etc/rig/key.pem"))
    assert any(
        n.startswith("zenoh.tls_certificate_file is set but no listen endpoint is tls/")
        for n in config.notes()
    )


def test_connecting_beyond_loopback_in_clear_text_is_a_note():
    config = parse_config(edited(r"^connect = \[\]", 'connect = ["tcp/10.0.0.1:7447"]'))
    assert any(
        n.startswith("zenoh.connect = 'tcp/10.0.0.1:7447' leaves this machine without TLS")
        for n in config.notes()
    )


def test_section_cross_checks_are_reported_at_once():
    text = edited(r"^fail_safe_spool = 0\.0", "fail_safe_spool = 1.0")
    text = text.replace('listen = ["tcp/127.0.0.1:7447"]', 'listen = ["tcp/0.0.0.0:7447"]')
    text = _with_tls(text, "/etc/rig/cert.pem", "")
    assert sorted(i.key for i in issues_of(text)) == [
        "valve_nodes.fail_safe_spool",
        "zenoh.listen",
        "zenoh.tls_private_key_file",
    ]


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.2.1:7447", True),  # all of 127.0.0.0/8
        ("udp/127.0.0.1:7447", True),
        ("tls/localhost:7447", True),
        ("tcp/LOCALHOST:7447", True),
        ("tcp/[::1]:7447", True),
        ("tcp/[::ffff:127.0.0.1]:7447", True),
        ("tcp/127.0.0.1:7447#iface=lo", True),
        ("quic/[::1]:7447?prio=1-7", True),
        ("unixsock-stream//tmp/rig.sock", True),  # a file of this machine
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:7447", False),
        ("tcp/192.168.1.5:7447", False),
        ("tcp/[fe80::1%eth0]:7447", False),
        ("tcp/[::ffff:10.0.0.1]:7447", False),
        ("tcp/rig.example.com:7447", False),
        ("tcp/localhost.example.com:7447", False),
        ("tcp/[::1:7447", False),  # unparsable: taken as reachable
        ("127.0.0.1:7447", False),  # no protocol
        ("", False),
    ],
)
def test_endpoint_is_loopback(endpoint, loopback):
    assert endpoint_is_loopback(endpoint) is loopback


# --- files that are not UTF-8 ------------------------------------------------------------


def test_a_config_file_that_is_not_utf8_is_one_issue(tmp_path: Path):
    path = tmp_path / "latin.toml"
    path.write_bytes(b"\xff\xfe" + SHIPPED.encode())
    with pytest.raises(ConfigError) as info:
        load_config(path)
    [issue] = info.value.issues
    assert (issue.key, issue.value) == ("(file)", str(path))
    assert issue.expected == "a UTF-8 text file (byte 0xff at position 0 is not UTF-8)"


def test_the_first_bad_byte_is_named(tmp_path: Path):
    path = tmp_path / "latin.toml"
    path.write_bytes(b"# r\xe9glage\n" + SHIPPED.encode())
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert [i.expected for i in info.value.issues] == [
        "a UTF-8 text file (byte 0xe9 at position 3 is not UTF-8)"
    ]


def test_a_scenario_file_that_is_not_utf8_is_one_issue(tmp_path: Path, config: RigConfig):
    from plant_sim.scenario import load_scenario

    path = tmp_path / "scenario.toml"
    path.write_bytes(b'name = "\xff"\n')
    with pytest.raises(ConfigError) as info:
        load_scenario(path, config.plant.mismatch)
    assert [str(i) for i in info.value.issues] == [
        f"(file) = '{path}': expected a UTF-8 text file (byte 0xff at position 8 is not UTF-8)"
    ]


def test_a_cross_section_refusal_comes_with_the_other_errors():
    text = edited(r"^min_supply_pressure_pa = 4\.0e6", "min_supply_pressure_pa = 9.0e6")
    text = re.sub(r"(?m)^seed = 1", "seed = -1", text)  # [plant]: a section it does not read
    assert [i.key for i in issues_of(text)] == ["plant.seed", "safety.min_supply_pressure_pa"]


def test_a_cross_section_check_skips_a_section_that_is_itself_wrong():
    # tank above supply: [hydraulics] says so; the minimum is not judged against it
    text = edited(r"^tank_pressure_pa = 2\.0e5", "tank_pressure_pa = 8.0e6")
    assert [i.key for i in issues_of(text)] == ["hydraulics.supply_pressure_pa"]


def _without_paper(tmp_path):
    import tomllib

    from rig.shipped import CONFIG as SHIPPED

    text = SHIPPED.read_text()
    tables = tomllib.loads(text)
    assert "paper" in tables
    # the file without its [paper.*] tables: everything before the first, and after
    lines, keep = [], True
    for line in text.splitlines():
        if line.startswith("["):
            keep = not line.startswith("[paper")
        if keep:
            lines.append(line)
    path = tmp_path / "no_paper.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.realtime
@pytest.mark.loop_free
def test_the_paper_section_is_optional_for_the_rig(tmp_path):
    """A config without [paper] (the seed paper's simulation inputs) is a rig's config:
    it loads, its tables round-trip, a lockstep run runs on it; `rigctl paper` refuses
    it in one line naming the section (exit 1)."""
    import subprocess
    import sys

    from rig.cli.lockstep import run_lockstep
    from rig.cli.run import demo_program
    from rig.config import config_from_mapping, config_to_mapping

    path = _without_paper(tmp_path)
    config = load_config(path)
    assert config.paper is None
    mapping = config_to_mapping(config)
    assert "paper" not in mapping and config_from_mapping(mapping) == config
    result = run_lockstep(config, demo_program()[:1], 0.3, keep_records=False)
    assert result.cycles == 300 and not result.faults
    done = subprocess.run(
        [sys.executable, "-m", "rig.cli", "paper", "--config", str(path), "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 1, done.stderr
    assert done.stderr.splitlines() == [
        f"rigctl: paper: {path} has no [paper] section (the two simulations' inputs:"
        " [paper.simulation1] and [paper.simulation2], as config/rig.toml has them)"
    ]


def test_a_paper_section_that_is_not_a_table_is_named(tmp_path):
    path = _without_paper(tmp_path)
    path.write_text('paper = "yes"\n' + path.read_text())
    with pytest.raises(ConfigError, match=r"paper"):
        load_config(path)
