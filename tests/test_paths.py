"""lab/paths.py: names from a page are plain names; files are created new, never through a symlink; command
line paths get a one-line error for each bad case (issue 14)."""

from __future__ import annotations

import pytest

from lab.errors import UserError
from lab.paths import create_new, free_name, inside, output_folder, plain_name, recording_target


def test_plain_names_and_probes():
    assert plain_name("run1", ".rrd") == "run1.rrd" and plain_name(" a-b_c.rrd ", ".rrd") == "a-b_c.rrd"
    for bad in ("/etc/x.rrd", "~/x.rrd", "../x.rrd", "a/b.rrd", "a\\b.rrd", ".x.rrd", "x..y.rrd", "x.txt",
                ".rrd", "", "x" * 200 + ".rrd", "a\x00.rrd", "é.rrd", None, 5, ["x.rrd"]):
        with pytest.raises(UserError):
            plain_name(bad, ".rrd")


def test_create_new_never_overwrites_nor_follows_a_link(tmp_path):
    p = create_new(inside(tmp_path / "rec", "a.rrd"))
    assert p.exists() and p.stat().st_size == 0
    with pytest.raises(UserError, match="already exists"):
        create_new(p)
    victim = tmp_path / "victim"
    victim.write_text("keep")
    (tmp_path / "rec" / "l.rrd").symlink_to(victim)
    with pytest.raises(UserError, match="already exists"):
        create_new(tmp_path / "rec" / "l.rrd")
    (tmp_path / "rec" / "dangling.rrd").symlink_to(tmp_path / "nowhere.rrd")
    with pytest.raises(UserError):
        create_new(tmp_path / "rec" / "dangling.rrd")
    assert victim.read_text() == "keep" and not (tmp_path / "nowhere.rrd").exists()
    assert free_name(tmp_path / "rec", "a.rrd") == "a-2.rrd"


def test_command_line_paths(tmp_path):
    (tmp_path / "old.rrd").write_bytes(b"x")
    (tmp_path / "folder.rrd").mkdir()
    assert recording_target(tmp_path / "new.rrd") == tmp_path / "new.rrd"
    for bad, why in ((tmp_path / "x.txt", "must end in .rrd"), (tmp_path / "missing" / "x.rrd", "does not exist"),
                     (tmp_path / "folder.rrd", "is a folder"), (tmp_path / "old.rrd", "never overwritten")):
        with pytest.raises(UserError, match=why):
            recording_target(bad)
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserError, match="is a file, not a folder"):
        output_folder(tmp_path / "file")
    with pytest.raises(UserError, match="is a file, not a folder"):
        output_folder(tmp_path / "file" / "sub")
    assert output_folder(tmp_path / "new" / "sub") == tmp_path / "new" / "sub"
