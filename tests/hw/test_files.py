"""Atomic outputs: whole or absent."""

import pytest

from hw import files


def test_failed_write_leaves_nothing(tmp_path):
    target = tmp_path / "out" / "data.bin"
    with pytest.raises(RuntimeError):
        with files.atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("crash mid-write")
    assert not target.exists()
    assert list(target.parent.iterdir()) == []  # the temporary is gone too


def test_existing_file_survives_a_failed_rewrite(tmp_path):
    target = tmp_path / "p.toml"
    files.atomic_write_text(target, "old\n")
    with pytest.raises(ValueError):
        with files.atomic_path(target) as tmp:
            tmp.write_text("new, incomplete")
            raise ValueError("bad input found late")
    assert target.read_text() == "old\n"
    files.atomic_write_bytes(target, b"new\n")
    assert target.read_bytes() == b"new\n"
