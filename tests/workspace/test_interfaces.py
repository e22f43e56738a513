"""Every feddpr interface imports and survives rclpy serialization unchanged."""
import re
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

MSG_DIR = Path(__file__).resolve().parents[2] / "ros2_ws" / "src" / "feddpr_msgs"


def interface_names(kind: str) -> list[str]:
    return sorted(p.stem for p in (MSG_DIR / kind).glob(f"*.{kind}"))


def fill(message, depth=0):
    """Set every field to a non-default value, recursively; return the message."""
    import array

    for name, type_name in message.get_fields_and_field_types().items():
        value = getattr(message, name)
        if type_name == "boolean":
            setattr(message, name, True)
        elif (type_name.startswith(("uint", "int")) and "[" not in type_name
              and "<" not in type_name):
            setattr(message, name, 7)
        elif type_name in ("float", "double"):
            setattr(message, name, 2.5)
        elif type_name == "string":
            setattr(message, name, f"text-{name}")
        elif type_name in ("sequence<float>", "sequence<double>"):
            setattr(message, name, array.array("f" if "float" in type_name else "d", [1.5, -2.0]))
        elif type_name.startswith("sequence<uint32"):
            setattr(message, name, array.array("I", [1, 2, 3]))
        elif type_name.startswith("sequence<string"):
            setattr(message, name, ["a", "b"])
        elif type_name.startswith("sequence<boolean"):
            setattr(message, name, [True, False])
        elif type_name.startswith("sequence<"):
            # nested message sequences: one filled element
            element_type = type_name[len("sequence<"):-1]
            pkg, _, cls = element_type.partition("/")
            module = __import__(f"{pkg}.msg", fromlist=[cls])
            if depth < 2:
                setattr(message, name, [fill(getattr(module, cls)(), depth + 1)])
        elif re.match(r"float\[\d+\]", type_name):
            setattr(message, name, np.array([0.25, -0.75], dtype=np.float32))
        elif hasattr(value, "get_fields_and_field_types"):
            fill(value, depth + 1)
    return message


def assert_same(a, b):
    for name in a.get_fields_and_field_types():
        x, y = getattr(a, name), getattr(b, name)
        if hasattr(x, "get_fields_and_field_types"):
            assert_same(x, y)
        elif isinstance(x, list) and x and hasattr(x[0], "get_fields_and_field_types"):
            assert len(x) == len(y)
            for u, v in zip(x, y):
                assert_same(u, v)
        else:
            assert list(np.atleast_1d(x)) == list(np.atleast_1d(y)), name


def test_every_interface_file_is_covered():
    assert len(interface_names("msg")) >= 7
    assert {"GetGlobalModel", "UploadUpdate"} <= set(interface_names("srv"))


@pytest.mark.parametrize("name", interface_names("msg"))
def test_message_round_trips(name):
    import feddpr_msgs.msg as msgs

    original = fill(getattr(msgs, name)())
    restored = deserialize_message(serialize_message(original), getattr(msgs, name))
    assert_same(original, restored)
    assert restored == original


@pytest.mark.parametrize("name", interface_names("srv"))
def test_service_round_trips(name):
    import feddpr_msgs.srv as srvs

    service = getattr(srvs, name)
    for part in (service.Request, service.Response):
        original = fill(part())
        assert deserialize_message(serialize_message(original), part) == original


def test_every_field_comment_names_a_unit_or_meaning():
    """Each field line of every interface carries a comment (its SI unit or meaning)."""
    for path in sorted(MSG_DIR.glob("msg/*.msg")) + sorted(MSG_DIR.glob("srv/*.srv")):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            stripped = line.strip()
            if not stripped or stripped.startswith("#") or stripped == "---":
                continue
            assert "#" in stripped, f"{path.name}:{number} has no unit/meaning comment: {line}"
