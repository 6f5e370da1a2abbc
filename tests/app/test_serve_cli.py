"""`serve`'s session opening: new, refused duplicate, and both forms of --resume."""
import argparse

import pytest

from app import server_cli


def parse(*argv):
    p = argparse.ArgumentParser()
    server_cli.add_arguments(p)
    return p.parse_args(list(argv))


def test_new_then_refused_then_resumed_by_dir_and_by_flag(tmp_path):
    data = str(tmp_path / "data")
    s = server_cli.open_session(parse("--protocol", "protocols/demo.toml", "--participant", "P01", "--data", data))
    path = s.path
    s.close()
    with pytest.raises(SystemExit, match="--resume"):
        server_cli.open_session(parse("--protocol", "protocols/demo.toml", "--participant", "P01", "--data", data))
    s2 = server_cli.open_session(parse("--resume", str(path)))
    assert s2.path == path and s2.meta["participant"] == "P01"
    s2.close()
    s3 = server_cli.open_session(parse("--protocol", "protocols/demo.toml", "--participant", "P01",
                                       "--data", data, "--resume"))
    assert s3.path == path
    s3.close()


def test_resume_of_a_missing_dir_and_missing_arguments_say_what_is_wrong(tmp_path):
    with pytest.raises(SystemExit, match="session.json missing"):
        server_cli.open_session(parse("--resume", str(tmp_path / "nope")))
    with pytest.raises(SystemExit, match="--protocol and --participant are required"):
        server_cli.open_session(parse("--participant", "P01"))
