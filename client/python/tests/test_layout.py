"""The ctypes mirrors equal the Rust schemas: every size, alignment, field offset and
iceoryx2 type name, as `graftd print-wire-layout` reports them, and the limits and
transport settings. A change on either side fails here."""

import ctypes
import json
import subprocess

import pytest

from graft_client import wire
from graft_client.wire import Limits

from conftest import graftd_bin, graftd_env


@pytest.fixture(scope="module")
def layout():
    out = subprocess.run([str(graftd_bin()), "print-wire-layout"], check=True, capture_output=True,
                         text=True, env=graftd_env(), timeout=60).stdout
    return json.loads(out)


def test_every_rust_wire_type_has_a_mirror_and_no_more(layout):
    assert layout["schema_version"] == wire.SCHEMA_VERSION
    assert sorted(layout["types"]) == sorted(wire.WIRE_TYPES)


@pytest.mark.parametrize("name", sorted(wire.WIRE_TYPES))
def test_mirror_matches_the_rust_layout(layout, name):
    rust = layout["types"][name]
    mirror = wire.WIRE_TYPES[name]
    assert mirror.type_name() == rust["type_name"]
    assert ctypes.sizeof(mirror) == rust["size"], f"{name} size"
    assert ctypes.alignment(mirror) == rust["align"], f"{name} alignment"
    py_fields = [f[0] for f in mirror._fields_]
    assert py_fields == [f["name"] for f in rust["fields"]], f"{name} fields"
    for field in rust["fields"]:
        descriptor = getattr(mirror, field["name"])
        assert (descriptor.offset, descriptor.size) == (field["offset"], field["size"]), \
            f"{name}.{field['name']}"


def test_iceoryx2_sees_the_rust_type_names():
    import iceoryx2 as iox2

    for name, mirror in wire.WIRE_TYPES.items():
        assert iox2.get_type_name(mirror) == mirror.type_name() == f"graft.{name}.v{wire.SCHEMA_VERSION}"
    # The slice payloads: [u8] pixels, [f32] disparity, as Rust names them.
    assert iox2.get_type_name(ctypes.c_uint8) == "u8"
    assert iox2.get_type_name(ctypes.c_float) == "f32"


def test_limits_and_transport_settings_match(layout):
    assert Limits().__dict__ == layout["limits"]
    t = layout["transport"]
    assert t == {
        "input_max_publishers": wire.INPUT_MAX_PUBLISHERS,
        "input_max_subscribers": wire.INPUT_MAX_SUBSCRIBERS,
        "input_buffer": wire.INPUT_BUFFER,
        "input_borrowed": wire.INPUT_BORROWED,
        "result_max_publishers": wire.RESULT_MAX_PUBLISHERS,
        "result_max_subscribers": wire.RESULT_MAX_SUBSCRIBERS,
        "result_buffer": wire.RESULT_BUFFER,
        "event_sample": wire.EVENT_SAMPLE,
        "event_notifier_dead": wire.EVENT_NOTIFIER_DEAD,
    }


def test_status_flags_name_themselves_as_graftd_logs_them():
    s = wire.Status.PREFILL_ONLY | wire.Status.MISSING_LIDAR
    assert s.names == ["prefill_only", "missing_lidar"]
    assert wire.Status(0).names == []
