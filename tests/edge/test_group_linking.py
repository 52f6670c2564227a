import numpy as np
import pytest

from edge.grouping.linking import link_groups


def test_far_members_of_one_label_are_separate_entities():
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [0.5, 0.5]])
    labels = np.array([3, 3, 3, -1])
    ent = link_groups(pos, labels)
    assert ent[0] == ent[1] and ent[2] != ent[0] and ent[3] not in (ent[0], ent[2])
    assert sorted(set(ent.tolist())) == [0, 1, 2]


def test_chain_linking_is_single_linkage():
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]])
    ent = link_groups(pos, np.array([1, 1, 1]), link_m=2.5)
    assert len(set(ent.tolist())) == 1


def test_different_labels_never_merge():
    ent = link_groups(np.zeros((2, 2)), np.array([0, 1]))
    assert ent.tolist() == [0, 1]


def test_bad_input():
    with pytest.raises(ValueError, match="finite"):
        link_groups(np.array([[np.nan, 0.0]]), np.array([0]))
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        link_groups(np.zeros((2, 3)), np.array([0, 0]))
    assert link_groups(np.zeros((0, 2)), np.zeros(0, int)).shape == (0,)
    with pytest.raises(ValueError, match="velocities"):  # checked even when nobody could link
        link_groups(np.zeros((1, 2)), np.array([0]), 2.5, np.array([[np.nan, 0.0]]), 0.5)


def test_long_chain_in_scrambled_order_is_one_entity_numbered_by_first_member():
    rng = np.random.default_rng(5)
    order = rng.permutation(40)
    pos = np.zeros((40, 2))
    pos[order, 0] = np.arange(40) * 2.0  # neighbours along the chain are 2 m apart, indices scrambled
    labels = np.full(40, 7)
    labels[order[-1]] = -1  # the chain's last member has no label: alone
    ent = link_groups(pos, labels, link_m=2.5)
    alone = order[-1]
    assert len(set(ent[np.arange(40) != alone].tolist())) == 1
    assert ent[0] == 0 and ent.max() == 1 and ent.dtype == np.int64  # ids numbered by first member


def test_velocity_test_splits_members_that_do_not_move_together():
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    vel = np.array([[1.0, 0.0], [1.1, 0.0], [-1.0, 0.0]])
    ent = link_groups(pos, np.array([0, 0, 0]), 2.5, vel, 0.5)
    assert ent.tolist() == [0, 0, 1]
    assert link_groups(pos, np.array([0, 0, 0]), 2.5, vel, np.inf).tolist() == [0, 0, 0]
