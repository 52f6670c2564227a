"""Loader tests: real files load with the documented counts; malformed files name file and line."""

from pathlib import Path

import numpy as np
import pytest

from edge.replay.ethucy import (
    DataFormatError,
    load_raw_scene,
    load_split_tables,
    merge_groups,
    read_group_lines,
    read_obsmat,
    read_split_file,
)


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_split_file_parses_int_and_float_frames(tmp_path):
    path = write(tmp_path, "a.txt", "0\t1.0\t1.5\t2.5\n10.0\t1.0\t1.6\t2.7\n")
    rows = read_split_file(path)
    assert rows.shape == (2, 4)
    np.testing.assert_allclose(rows[1], [10.0, 1.0, 1.6, 2.7])


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("0\t1\t1.0\t2.0\n10\t1\t1.0\n", 2, "expected 4 columns"),  # truncated line
        ("0\t1\t1.0\t2.0\n10\t1\tabc\t2.0\n", 2, "not a number"),
        ("0\t1\t1.0\tnan\n", 1, "non-finite"),
        ("10\t1\t1.0\t2.0\n0\t1\t1.0\t2.0\n", 2, "sorted"),
        ("0\t1\t1.0\t2.0\n0\t1\t1.5\t2.0\n", 2, "duplicate"),
        ("0\t1.5\t1.0\t2.0\n", 1, "integers"),
    ],
)
def test_split_file_errors_name_file_and_line(tmp_path, text, line, words):
    path = write(tmp_path, "bad.txt", text)
    with pytest.raises(DataFormatError) as err:
        read_split_file(path)
    assert f"{path}:{line}:" in str(err.value)
    assert words in str(err.value)


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(DataFormatError, match="file not found"):
        read_split_file(tmp_path / "nope.txt")
    with pytest.raises(DataFormatError, match="no data rows"):
        read_split_file(write(tmp_path, "empty.txt", "\n\n"))


def test_obsmat_takes_columns_3_and_5(tmp_path):
    line = "7.8e+02 1.0e+00 8.0e+00 0.0e+00 3.0e+00 1.5e+00 0.0e+00 2.5e-01\n"
    rows = read_obsmat(write(tmp_path, "obsmat.txt", line))
    np.testing.assert_allclose(rows[0], [780.0, 1.0, 8.0, 3.0, 1.5, 0.25])
    with pytest.raises(DataFormatError, match=r"obsmat.txt:2: expected 8 columns"):
        read_obsmat(write(tmp_path, "obsmat.txt", line + "7.86e+02 1.0 8.0 0.0\n"))


def test_union_find_merges_lines_sharing_an_id():
    # eth-like quirks: a repeated id within a line and ids on several lines
    lines = [[240, 239, 238, 237], [241, 242, 238], [242, 241], [5, 4], [9]]
    groups = merge_groups(lines)
    assert groups == [frozenset({4, 5}), frozenset({237, 238, 239, 240, 241, 242})]


def test_union_find_chain_is_transitive():
    assert merge_groups([[1, 2], [3, 4], [2, 3]]) == [frozenset({1, 2, 3, 4})]


def test_group_lines_skip_count_header_and_dedupe(tmp_path):
    path = write(tmp_path, "groups.txt", "2\n1 2 2\n\n3 4")
    assert read_group_lines(path) == [[1, 2], [3, 4]]
    with pytest.raises(DataFormatError, match=r"groups.txt:2: group member 'x'"):
        read_group_lines(write(tmp_path, "groups.txt", "1 2\n3 x\n"))


@pytest.mark.parametrize(
    "scene, n_groups, sizes",
    [
        ("eth", 58, {2: 37, 3: 10, 4: 5, 5: 1, 6: 5}),
        ("hotel", 41, {2: 38, 3: 3}),
        ("zara01", 45, {2: 36, 3: 7, 4: 1, 5: 1}),
        ("zara02", 58, {2: 52, 3: 6}),
        ("students03", 101, {2: 79, 3: 14, 4: 7, 6: 1}),
    ],
)
def test_real_group_counts_match_format_md(scene, n_groups, sizes):
    table = load_raw_scene(scene)
    assert len(table.groups) == n_groups
    counts: dict[int, int] = {}
    for g in table.groups:
        counts[len(g)] = counts.get(len(g), 0) + 1
    assert counts == sizes
    assert set().union(*table.groups) <= set(table.ped_ids.tolist())


def test_raw_eth_shape_and_step():
    table = load_raw_scene("eth")
    assert table.positions_m.shape[1] == 360 and table.frames.size == 1448
    assert int(table.present.sum()) == 8908
    assert table.dt_s == 0.4


def test_split_tables_carry_groups_only_where_ids_match():
    tables = {t.name: t for t in load_split_tables("zara1", "train")}
    assert tables["crowds_zara02"].groups and not tables["students003"].groups
    eth = load_split_tables("eth", "test")[0]
    assert eth.name == "biwi_eth" and abs(eth.dt_s - 2 / 3) < 1e-12
