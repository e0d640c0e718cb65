"""The communication graph of the formation, paper eq. (1).

``G = (V, E, A)`` is a directed graph over the robots with adjacency ``A = [a_ij]``: ``a_ij = 1``
when robot i *receives* the predicted states of robot j (so information flows j -> i). Robots are
numbered 1..M in messages, files and plots (as in the paper) and indexed 0..M-1 in arrays.

A graph is validated on construction: square 0/1 matrix, no self loops, the leader receives from
nobody (its cost has tracking and effort terms only), and every follower *reaches the leader*:
following "receives from" edges from the follower one arrives at the leader, so the leader's
intent propagates to everyone.
"""

from __future__ import annotations

from collections import deque
from typing import Iterable, Sequence

import numpy as np

from .errors import GraphError

__all__ = ["Graph", "PAPER_EDGES"]

PAPER_EDGES: tuple[tuple[int, int], ...] = ((2, 1), (3, 1), (4, 2), (5, 3))
"""The paper's five-robot graph as (receiver, sender) pairs, 1-based: a21 = a31 = a42 = a53 = 1."""


class Graph:
    """Directed communication graph with adjacency ``a_ij = 1`` if robot i receives from robot j.

    Parameters
    ----------
    adjacency : array_like, shape (M, M)
        0/1 matrix (booleans accepted).
    leader : int
        1-based number of the leader robot (default 1).

    Raises
    ------
    GraphError
        With a message naming ``adjacency`` or ``leader`` when the graph is invalid.
    """

    def __init__(self, adjacency: Sequence[Sequence[float]] | np.ndarray, leader: int = 1):
        try:
            A = np.array(adjacency, dtype=float)
        except (TypeError, ValueError):
            raise GraphError("adjacency must be a square 0/1 matrix (list of lists).") from None
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
            raise GraphError(f"adjacency must be a square (M, M) matrix; got shape {A.shape}.")
        if not np.all((A == 0) | (A == 1)):
            raise GraphError(
                "adjacency entries must be 0 or 1 (a_ij = 1: robot i receives from j)."
            )
        M = A.shape[0]
        if isinstance(leader, bool) or not isinstance(leader, (int, np.integer)):
            raise GraphError(f"leader must be a robot number 1..{M}; got {leader!r}.")
        if not 1 <= leader <= M:
            raise GraphError(f"leader={leader} is out of range; robots are numbered 1..{M}.")
        self.adjacency = A.astype(int)
        self.adjacency.setflags(write=False)
        self.n_robots = M
        self.leader = int(leader) - 1  # 0-based index
        self._validate()
        self._neighbours = tuple(
            tuple(int(j) for j in np.flatnonzero(self.adjacency[i])) for i in range(M)
        )

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_edges(
        cls, edges: Iterable[Sequence[int]], n_robots: int, leader: int = 1
    ) -> "Graph":
        """Build from 1-based ``(receiver, sender)`` pairs, e.g. ``[(2, 1), (3, 1)]``.

        Raises
        ------
        GraphError
            If ``n_robots`` is not a positive integer or an edge names an unknown robot.
        """
        if isinstance(n_robots, bool) or not isinstance(n_robots, (int, np.integer)) \
                or n_robots < 1:
            raise GraphError(f"n_robots must be a positive integer; got {n_robots!r}.")
        A = np.zeros((n_robots, n_robots), dtype=int)
        for e in edges:
            try:
                i, j = (int(v) for v in e)
            except (TypeError, ValueError):
                raise GraphError(
                    f"edges: {e!r} is not a (receiver, sender) pair of robot numbers."
                ) from None
            for v in (i, j):
                if not 1 <= v <= n_robots:
                    raise GraphError(
                        f"edges: robot {v} in edge {tuple(e)} is out of range 1..{n_robots}."
                    )
            A[i - 1, j - 1] = 1
        return cls(A, leader=leader)

    @classmethod
    def paper(cls) -> "Graph":
        """The paper's five-robot graph (section 4): a21 = a31 = a42 = a53 = 1, leader 1."""
        return cls.from_edges(PAPER_EDGES, 5, leader=1)

    # ------------------------------------------------------------------ validation
    def _validate(self) -> None:
        A = self.adjacency
        M = self.n_robots
        loops = np.flatnonzero(np.diag(A))
        if loops.size:
            raise GraphError(
                f"adjacency has self loops at robot(s) {[int(i) + 1 for i in loops]}; "
                "the diagonal must be zero (a robot does not send to itself)."
            )
        if A[self.leader].any():
            senders = [int(j) + 1 for j in np.flatnonzero(A[self.leader])]
            raise GraphError(
                f"adjacency: the leader (robot {self.leader + 1}) receives from robot(s) "
                f"{senders}; "
                "the leader follows its path only, so its row must be zero."
            )
        # Breadth-first search from the leader along the flow of information j -> i (a_ij = 1).
        reached = np.zeros(M, dtype=bool)
        reached[self.leader] = True
        queue = deque([self.leader])
        while queue:
            j = queue.popleft()
            for i in np.flatnonzero(A[:, j]):
                if not reached[i]:
                    reached[i] = True
                    queue.append(int(i))
        cut = [int(i) + 1 for i in np.flatnonzero(~reached)]
        if cut:
            raise GraphError(
                f"adjacency: follower robot(s) {cut} cannot reach the leader (robot "
                f"{self.leader + 1}) along 'receives from' edges; add an edge so that each "
                "follower receives, directly or through other followers, from the leader."
            )

    # ------------------------------------------------------------------ queries
    @property
    def followers(self) -> tuple[int, ...]:
        """0-based indices of the followers."""
        return tuple(i for i in range(self.n_robots) if i != self.leader)

    def neighbours(self, i: int) -> tuple[int, ...]:
        """0-based indices j with ``a_ij = 1`` (the robots whose predictions robot i uses)."""
        return self._neighbours[i]

    def listeners(self, j: int) -> tuple[int, ...]:
        """0-based indices i with ``a_ij = 1`` (the robots robot j sends its prediction to)."""
        return tuple(int(i) for i in np.flatnonzero(self.adjacency[:, j]))

    def order(self) -> tuple[int, ...]:
        """A solve order that puts every robot after the robots it receives from when possible
        (breadth-first from the leader; used by the sequential Gauss-Seidel exchange)."""
        depth = self.depths()
        return tuple(sorted(range(self.n_robots), key=lambda i: (depth[i], i)))

    def depths(self) -> np.ndarray:
        """Number of hops from the leader to each robot (leader 0), shape (M,)."""
        A = self.adjacency
        d = np.full(self.n_robots, -1)
        d[self.leader] = 0
        queue = deque([self.leader])
        while queue:
            j = queue.popleft()
            for i in np.flatnonzero(A[:, j]):
                if d[i] < 0:
                    d[i] = d[j] + 1
                    queue.append(int(i))
        return d

    def edges(self) -> list[tuple[int, int]]:
        """1-based ``(receiver, sender)`` pairs."""
        return [(int(i) + 1, int(j) + 1) for i, j in zip(*np.nonzero(self.adjacency))]

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Graph)
            and self.leader == other.leader
            and np.array_equal(self.adjacency, other.adjacency)
        )

    def __repr__(self) -> str:
        return f"Graph(n_robots={self.n_robots}, leader={self.leader + 1}, edges={self.edges()})"
