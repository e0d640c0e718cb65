"""Communication graph, eq. (1): the paper's preset and validation errors."""

import numpy as np
import pytest

from dmpc import ConfigError, Graph, GraphError


def test_paper_graph():
    g = Graph.paper()
    A = np.zeros((5, 5), dtype=int)
    A[1, 0] = A[2, 0] = A[3, 1] = A[4, 2] = 1  # a21 = a31 = a42 = a53 = 1
    np.testing.assert_array_equal(g.adjacency, A)
    assert g.leader == 0
    assert g.neighbours(3) == (1,)  # robot 4 receives from robot 2
    assert g.listeners(0) == (1, 2)  # the leader sends to robots 2 and 3
    assert g.followers == (1, 2, 3, 4)
    assert list(g.depths()) == [0, 1, 1, 2, 2]
    assert g.edges() == [(2, 1), (3, 1), (4, 2), (5, 3)]


def test_any_valid_graph_is_accepted():
    g = Graph.from_edges([(2, 1), (3, 2), (4, 3), (4, 1)], 4)  # a chain plus a shortcut
    assert g.neighbours(3) == (0, 2)
    assert g.order() == (0, 1, 3, 2)


def test_graph_error_is_a_config_error():
    assert issubclass(GraphError, ConfigError) and issubclass(GraphError, ValueError)


@pytest.mark.parametrize(
    "adjacency, match",
    [
        ([[0, 0], [1, 1]], r"adjacency has self loops at robot\(s\) \[2\]"),
        ([[0, 0, 0], [1, 0, 0]], r"adjacency must be a square"),
        ([[0, 0], [2, 0]], r"adjacency entries must be 0 or 1"),
        ([[0, 1], [1, 0]], r"adjacency: the leader \(robot 1\) receives from"),
        ([[0, 0, 0], [1, 0, 0], [0, 0, 0]], r"follower robot\(s\) \[3\] cannot reach the leader"),
        # robots 3 and 4 only listen to each other: a cycle cut off from the leader
        ([[0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]],
         r"follower robot\(s\) \[3, 4\] cannot reach the leader"),
    ],
)
def test_invalid_adjacency(adjacency, match):
    with pytest.raises(GraphError, match=match):
        Graph(adjacency)


def test_invalid_leader_and_edges():
    with pytest.raises(GraphError, match=r"leader=7 is out of range"):
        Graph(np.zeros((3, 3)), leader=7)
    with pytest.raises(GraphError, match=r"edges: robot 6 in edge \(6, 1\) is out of range"):
        Graph.from_edges([(6, 1)], 5)
    with pytest.raises(GraphError, match=r"n_robots must be a positive integer"):
        Graph.from_edges([], 0)
