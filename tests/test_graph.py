import pytest

from common.graph import GraphError, build_formation

SLOTS = {0: (0.0, 0.0), 1: (3.0, 3.0), 2: (-3.0, 3.0), 3: (-3.0, -3.0), 4: (3.0, -3.0)}
PAPER = {1: {0: 1.0}, 2: {1: 1.0}, 3: {0: 1.0}, 4: {2: 0.5, 3: 0.5}}


def test_paper_graph_offsets_and_order() -> None:
    f = build_formation(SLOTS, PAPER)
    assert f.order == (0, 1, 2, 3, 4)
    assert f.in_neighbours(4) == (2, 3)
    assert f.out_neighbours(0) == (1, 3)
    e = f.in_edges[4][0]
    assert (e.name, e.weight, e.offset) == ("4<-2", 0.5, (6.0, -6.0, 0.0))
    assert f.depth(4) == 3


def test_topological_order_puts_neighbours_first() -> None:
    f = build_formation(
        {0: (0, 0), 1: (1, 0), 2: (2, 0), 3: (3, 0)}, {1: {3: 1.0}, 3: {2: 1.0}, 2: {0: 1.0}}
    )
    assert f.order == (0, 2, 3, 1)


@pytest.mark.parametrize(
    ("neighbours", "message"),
    [
        ({**PAPER, 1: {0: 0.5, 4: 0.5}}, r"cycle: 1 <- 4 <- 2 <- 1"),
        ({**PAPER, 0: {1: 1.0}}, r"vessel 0 \(the leader\) must have no in-neighbours"),
        ({k: v for k, v in PAPER.items() if k != 3}, r"vessel 3: has no in-neighbours"),
        ({**PAPER, 4: {2: 0.5, 3: 0.6}}, r"vessel 4: in-neighbour weights sum to 1.1"),
        ({**PAPER, 4: {2: 1.5, 3: -0.5}}, r"edge 4<-3: weight -0.5 must be positive"),
        ({**PAPER, 4: {2: 0.5, 9: 0.5}}, r"edge 4<-9: vessel 9 is not in the fleet"),
        ({**PAPER, 2: {2: 1.0}}, r"edge 2<-2: a vessel cannot listen to itself"),
        ({**PAPER, 7: {0: 1.0}}, r"vessel 7: has in-neighbours but is not in the fleet"),
    ],
)
def test_invalid_graphs_name_the_culprit(neighbours, message) -> None:
    with pytest.raises(GraphError, match=message):
        build_formation(SLOTS, neighbours)


def test_missing_leader() -> None:
    with pytest.raises(GraphError, match="leader"):
        build_formation({1: (0.0, 0.0)}, {1: {0: 1.0}})
