"""The wire format against an independent byte-by-byte encoding that follows docs/protocol.md."""

import math
import re
import struct
from pathlib import Path

import pytest

from jexo import names
from jexo.serve import protocol as p

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def le_u(value: int, size: int) -> bytes:
    return value.to_bytes(size, "little")


def le_f64(x: float) -> bytes:
    return struct.pack("<d", x)  # one float at a time: the layout is built by hand below


def sensor_bytes_by_hand(seq, client_ns, t, values, magic=b"JXSN", version=1) -> bytes:
    return (magic + le_u(version, 2) + le_u(0, 2) + le_u(seq, 4) + le_u(client_ns, 8)
            + le_f64(t) + b"".join(le_f64(v) for v in values))


def reference_fields():
    j = len(names.JOINTS)
    return dict(status=3, seq_answered=2**32 - 1, step_index=7, client_time_ns=2**63 + 5,
                server_time_ns=1_700_000_000_123_456_789, step_latency_s=0.0021,
                theta_d=tuple(0.1 * i for i in range(j)),
                dtheta_d=tuple(-0.2 * i for i in range(j)), K=(80.0, 79.5, 60.0, 0.0),
                D=(8.0, 7.0, 6.0, 0.5), mu_f=tuple(i / 7 for i in range(12)),
                sigma_f=tuple(1e-3 * i for i in range(12)))


def test_sensor_layout_matches_the_documented_bytes():
    values = tuple(math.sin(i) for i in range(15))
    message = p.SensorMessage(seq=123456, client_time_ns=2**40 + 3, sample_time_s=12.5,
                              values=values)
    assert p.pack_sensor(message) == sensor_bytes_by_hand(123456, 2**40 + 3, 12.5, values)
    assert p.SENSOR_SIZE == 148


def test_reference_layout_matches_the_documented_bytes():
    f = reference_fields()
    by_hand = (b"JXRF" + le_u(1, 2) + le_u(f["status"], 2) + le_u(f["seq_answered"], 4)
               + le_u(f["step_index"], 4) + le_u(f["client_time_ns"], 8)
               + le_u(f["server_time_ns"], 8) + le_f64(f["step_latency_s"])
               + b"".join(le_f64(x) for key in ("theta_d", "dtheta_d", "K", "D", "mu_f",
                                                "sigma_f") for x in f[key]))
    assert p.pack_reference(p.ReferenceMessage(**f)) == by_hand
    assert p.unpack_reference(by_hand) == p.ReferenceMessage(**f)
    assert p.REFERENCE_SIZE == len(by_hand) == 360


def test_sensor_round_trip_keeps_nan_inf_and_names():
    sample = {"time": 1.25, **{name: float(i) for i, name in enumerate(p.SENSOR_FIELDS)}}
    sample["knee_r"], sample["fsr_l"] = float("nan"), float("-inf")
    message = p.SensorMessage.from_columns(9, 42, sample)
    back = p.unpack_sensor(p.pack_sensor(message)).as_columns()
    assert back.keys() == sample.keys()
    for name, value in sample.items():
        assert back[name] == value or (math.isnan(value) and math.isnan(back[name]))


def test_sensor_fields_are_the_log_columns():
    assert set(p.SENSOR_FIELDS) == set(names.LOG_COLUMNS) - {"time", "heel_strike_l",
                                                              "heel_strike_r"}


@pytest.mark.parametrize("datagram, reason", [
    (b"", "truncated"),
    (b"JXS", "truncated"),
    (sensor_bytes_by_hand(1, 0, 0.0, [0.0] * 15)[:-1], "truncated"),
    (sensor_bytes_by_hand(1, 0, 0.0, [0.0] * 15) + b"\0", "malformed"),
    (sensor_bytes_by_hand(1, 0, 0.0, [0.0] * 15, magic=b"JXRF"), "wrong_magic"),
    (b"\xff" * 148, "wrong_magic"),
    (sensor_bytes_by_hand(1, 0, 0.0, [0.0] * 15, version=2), "wrong_version"),
    (sensor_bytes_by_hand(1, 0, 0.0, [0.0] * 15, version=0)[:10], "wrong_version"),
])
def test_invalid_sensor_datagrams_name_their_reason(datagram, reason):
    with pytest.raises(p.ProtocolError) as info:
        p.unpack_sensor(datagram)
    assert info.value.reason == reason and info.value.reason in p.DROP_REASONS
    assert str(info.value)  # a message a person can read


def test_pack_refuses_wrong_lengths():
    with pytest.raises(p.ProtocolError, match="15 values"):
        p.pack_sensor(p.SensorMessage(0, 0, 0.0, (0.0,) * 14))
    f = reference_fields()
    f["K"] = (1.0, 2.0)
    with pytest.raises(p.ProtocolError, match="reference needs"):
        p.pack_reference(p.ReferenceMessage(**f))


def test_status_codes_round_trip_and_unknown_is_other():
    assert all(names.status_name(code) == name for name, code in names.STATUS_CODES.items())
    table = DOC.read_text().split("### Status codes")[1].split("\n## ")[0]
    documented = dict((name, int(code)) for code, name in
                      re.findall(r"^\| (\d+) \| `(\w+)` \|", table, flags=re.MULTILINE))
    assert documented == names.STATUS_CODES  # the table for humans is the code's table
    f = reference_fields()
    f["status"] = 77
    assert p.ReferenceMessage(**f).status_name == "other"


@pytest.mark.parametrize("title, size, fmt", [
    ("Sensor datagram", 148, p.SENSOR_FORMAT),
    ("Reference datagram", 360, p.REFERENCE_FORMAT),
])
def test_documented_table_is_contiguous_and_matches_the_struct(title, size, fmt):
    section = DOC.read_text().split(f"## {title}")[1].split("\n## ")[0]
    assert f"{size} bytes, `\"{fmt}\"`" in section
    rows = re.findall(r"^\| (\d+) \| (\d+) \|", section, flags=re.MULTILINE)
    offset = 0
    for start, length in rows:
        assert int(start) == offset
        offset += int(length)
    assert offset == size == struct.calcsize(fmt)
