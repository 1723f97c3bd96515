"""Manifests: rows stay inside the manifest's folder unless allow_outside names another."""

import pytest

from capture import ManifestEntry, read_manifest, write_manifest


def _layout(tmp_path):
    data = tmp_path / "data"
    (data / "walkers" / "w1").mkdir(parents=True)
    (tmp_path / "shared" / "w2").mkdir(parents=True)
    return data, tmp_path / "shared"


def test_round_trip_inside(tmp_path):
    data, _ = _layout(tmp_path)
    entries = [ManifestEntry("s1", "0", data / "walkers" / "w1", data / "walkers" / "w1" / "t.npz")]
    for name in ("m.csv", "m.json"):
        back = read_manifest(write_manifest(entries, data / name))
        assert back == [
            ManifestEntry(
                "s1",
                "0",
                (data / "walkers" / "w1").resolve(),
                (data / "walkers" / "w1" / "t.npz").resolve(),
            )
        ]


@pytest.mark.parametrize("row", ["../shared/w2", "{shared}/w2", "link", "/etc"])
def test_rows_outside_the_folder_are_refused(tmp_path, row):
    data, shared = _layout(tmp_path)
    (data / "link").symlink_to(shared / "w2")
    path = data / "m.csv"
    path.write_text(f"subject,session,path\ns1,0,{row.format(shared=shared)}\n")
    with pytest.raises(ValueError, match=r"entry 0 path .* outside .*--allow-outside DIR"):
        read_manifest(path)


def test_allow_outside_admits_one_more_folder(tmp_path):
    data, shared = _layout(tmp_path)
    path = data / "m.csv"
    path.write_text(
        f"subject,session,path,truth\ns1,0,{shared}/w2,../shared/w2/t.npz\ns2,0,walkers/w1,\n"
    )
    entries = read_manifest(path, allow_outside=shared)
    assert [e.path for e in entries] == [
        (shared / "w2").resolve(),
        (data / "walkers" / "w1").resolve(),
    ]
    path.write_text("subject,session,path\ns1,0,/etc\n")
    with pytest.raises(ValueError, match="outside"):
        read_manifest(path, allow_outside=shared)
    with pytest.raises(ValueError, match="allow_outside must be an existing folder"):
        read_manifest(path, allow_outside=tmp_path / "nope")


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("m.json", "[" * 100_000, "nested too deeply"),
        (
            "m.json",
            '{"entries": [{"subject": "s", "session": "0", "path": ["w"]}]}',
            "must be a string",
        ),
        ("m.csv", b"subject,session,path\ns\xe9,0,w\n", "not UTF-8"),
        ("m.csv", "subject,session,path\ns,0," + "a" * 200_000 + "\n", "not valid CSV"),
    ],
)
def test_malformed_manifests_give_one_line_value_error(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ValueError, match=message) as info:
        read_manifest(path)
    assert "\n" not in str(info.value)
