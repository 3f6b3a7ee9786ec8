import json

import pytest

from uni6d.files import atomic_write, link_atomic, write_json_atomic, write_text_atomic


def test_atomic_write_replaces_only_on_success(tmp_path):
    path = tmp_path / "sub" / "result.txt"
    write_text_atomic(path, "old")
    with pytest.raises(RuntimeError):
        with atomic_write(path) as f:
            f.write("half-written")
            raise RuntimeError("crash in the middle")
    assert path.read_text() == "old"
    assert [p.name for p in path.parent.iterdir()] == ["result.txt"]  # no temp file left
    write_text_atomic(path, "new")
    assert path.read_text() == "new"


def test_json_inf_becomes_null(tmp_path):
    path = write_json_atomic(tmp_path / "r.json", {"add": [0.01, float("inf")], "nan": float("nan"), "n": 3})
    assert json.loads(path.read_text()) == {"add": [0.01, None], "nan": None, "n": 3}


def test_bad_mode():
    with pytest.raises(ValueError, match="mode"):
        with atomic_write("x", "a"):
            pass


def test_written_files_get_the_usual_permissions(tmp_path):
    import os

    umask = os.umask(0)
    os.umask(umask)
    path = write_text_atomic(tmp_path / "shared.txt", "x")
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_missing_folders_are_what_a_mkdir_would_create(tmp_path):
    from uni6d.files import missing_folders

    assert missing_folders(tmp_path) == []
    assert missing_folders(tmp_path / "a" / "b") == [tmp_path / "a", tmp_path / "a" / "b"]
    (tmp_path / "a").mkdir()
    assert missing_folders(tmp_path / "a" / "b") == [tmp_path / "a" / "b"]


def test_a_linked_name_keeps_its_bytes_when_the_source_is_rewritten(tmp_path):
    src, dst = tmp_path / "last.pth", tmp_path / "sub" / "final.pth"
    write_text_atomic(src, "v1")
    write_text_atomic(dst.parent / "final.pth", "old")  # replaced, not appended to
    assert link_atomic(src, dst) == dst
    assert dst.read_text() == "v1" and dst.stat().st_ino == src.stat().st_ino  # one file, two names
    write_text_atomic(src, "v2")  # a later checkpoint under the first name
    assert src.read_text() == "v2" and dst.read_text() == "v1"
    assert link_atomic(dst, dst) == dst and dst.read_text() == "v1"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["final.pth", "last.pth", "sub"]  # no temporaries


def test_a_linked_name_is_a_copy_where_there_are_no_hard_links(tmp_path, monkeypatch):
    import os

    def no_links(*args, **kwargs):
        raise OSError("Operation not permitted")

    monkeypatch.setattr(os, "link", no_links)
    src, dst = tmp_path / "a", tmp_path / "b"
    write_text_atomic(src, "bytes")
    link_atomic(src, dst)
    assert dst.read_text() == "bytes" and dst.stat().st_ino != src.stat().st_ino
    with pytest.raises(FileNotFoundError):
        link_atomic(tmp_path / "missing", tmp_path / "c")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]
