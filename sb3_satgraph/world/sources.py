"""World graphs other than the lattice (MODEL.md 12): user graphs and PRMs on a map.

* :func:`load_user_graph`: a ``networkx.Graph`` whose nodes carry positions (``x``, ``y``
  or ``pos``, metres), or the path of a ``.graphml`` / node-link ``.json`` file of one.
  Self-loops and parallel edges are dropped, the largest connected component is kept (ties:
  the component with the smallest label), nodes are numbered in the sorted order of their
  labels and the labels are kept (``graph.labels``).
* :func:`prm_graph`: ``prm_nodes`` points drawn uniformly in a map's free space, each
  joined to its ``prm_k`` nearest within ``prm_radius`` metres whose segment is
  collision-free; a node's edges beyond ``max_degree`` are dropped, longest first; the
  largest connected component is kept.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from sb3_satgraph.world.graph import MAX_DEGREE, OccupancyGrid, WorldGraph

#: The most nodes a user graph or a PRM may have (as many as lattice points).
MAX_GRAPH_NODES = 100_000
GRAPH_SUFFIXES = (".graphml", ".json")


def _read_file(path: Path):
    import networkx as nx

    if not path.is_file():
        raise ValueError(f"graph: {str(path)!r} is not an existing .graphml or .json file")
    suffix = path.suffix.lower()
    if suffix not in GRAPH_SUFFIXES:
        raise ValueError(f"graph: {path} must be a .graphml or node-link .json file")
    try:
        if suffix == ".graphml":
            return nx.read_graphml(path)
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict) or "nodes" not in data:
            raise ValueError("not a node-link mapping with 'nodes'")
        links = "links" if "links" in data else "edges"
        try:
            return nx.node_link_graph(data, edges=links)
        except TypeError:  # networkx < 3.4 names the keyword `link`
            return nx.node_link_graph(data, link=links)
    except Exception as error:  # networkx and the parsers raise many kinds
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise ValueError(f"graph: cannot read {path} as a graph ({reason})") from None


def _position(label: Any, data: dict) -> tuple[float, float]:
    if "x" in data and "y" in data:
        value = (data["x"], data["y"])
    elif "pos" in data:
        value = data["pos"]
    else:
        raise ValueError(f"graph: node {label!r} has no position (attributes x, y or pos)")
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"graph: node {label!r} has a position that is not two numbers") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"graph: node {label!r} has a position that is not finite")
    return x, y


def _sort_key(label: Any) -> tuple[str, Any]:
    # Labels of mixed types (ints and strings) still sort: by type name, then value.
    return (type(label).__name__, label)


def load_user_graph(
    source: Any, max_degree: int | None = None, occupancy: OccupancyGrid | None = None
) -> WorldGraph:
    """A :class:`~sb3_satgraph.world.graph.WorldGraph` from a networkx graph or a file.

    Parameters
    ----------
    source : networkx.Graph or path
        The graph, or a ``.graphml`` / node-link ``.json`` file of one.
    max_degree : int, optional
        K; default the graph's largest degree (at most :data:`MAX_DEGREE`).
    occupancy : OccupancyGrid, optional
        The map the graph lies on (for line of sight), if any.

    Raises
    ------
    ValueError
        Naming ``graph`` (or ``max_degree``): not a graph, a node without a position,
        fewer than two nodes in the largest component, more than 100000 nodes, a degree
        above ``max_degree`` or above 16.
    """
    import networkx as nx

    if isinstance(source, (str, os.PathLike)):
        source = _read_file(Path(source))
    if not isinstance(source, nx.Graph):
        raise ValueError(
            "graph must be None (the lattice), 'prm', a networkx.Graph or the path of a "
            f".graphml / .json file, got {type(source).__name__}"
        )
    if source.number_of_nodes() > MAX_GRAPH_NODES:
        raise ValueError(f"graph: {source.number_of_nodes()} nodes; at most {MAX_GRAPH_NODES}")
    simple = (
        nx.Graph(source.to_undirected(as_view=True)) if source.is_directed() else nx.Graph(source)
    )
    simple.remove_edges_from(list(nx.selfloop_edges(simple)))
    if simple.number_of_nodes() == 0:
        raise ValueError("graph: the graph has no node")
    components = sorted(
        nx.connected_components(simple),
        key=lambda c: (-len(c), _sort_key(min(c, key=_sort_key))),
    )
    keep = components[0]
    if len(keep) < 2:
        raise ValueError(
            "graph: the largest connected component has one node; a world graph needs at "
            "least two connected nodes"
        )
    labels = sorted(keep, key=_sort_key)
    index = {label: i for i, label in enumerate(labels)}
    positions = np.array([_position(label, source.nodes[label]) for label in labels])
    edges = np.array([(index[a], index[b]) for a, b in simple.subgraph(keep).edges()])
    largest = max(d for _, d in simple.subgraph(keep).degree())
    if max_degree is None and largest > MAX_DEGREE:
        raise ValueError(
            f"max_degree: the graph has a node with {largest} neighbours; at most "
            f"{MAX_DEGREE} move slots"
        )
    coincident = len(np.unique(positions, axis=0)) < len(positions)
    if coincident:
        raise ValueError("graph: two nodes have the same position")
    return WorldGraph.from_edges(positions, edges, max_degree, occupancy, labels)


def prm_graph(
    occupancy: OccupancyGrid,
    num_nodes: int,
    k: int,
    radius: float,
    max_degree: int,
    rng: np.random.Generator,
    spacing: float | None = None,
) -> WorldGraph:
    """A probabilistic roadmap on ``occupancy`` (MODEL.md 12), drawn from ``rng``.

    ``num_nodes`` points uniform in the free space; each is joined to those of its ``k``
    nearest others within ``radius`` metres whose straight segment crosses no occupied
    cell (a blocked one is not replaced by the next nearest; edges are undirected, so a
    node may end up with more than ``k``); where a node has more
    than ``max_degree`` edges, the longest edges at such nodes are dropped first; the
    largest connected component is kept (its nodes in drawing order). ``spacing``: the
    metres of one cell when drawn (the env's ``resolution``).

    Raises
    ------
    ValueError
        Naming ``prm_radius`` if the largest component has fewer than two nodes.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    points = occupancy.sample_free(num_nodes, rng)
    tree = cKDTree(points)
    count = min(k + 1, num_nodes)
    # Missing neighbours (none within the radius) come back as index num_nodes.
    _, nearest = tree.query(points, k=count, distance_upper_bound=radius)
    nearest = nearest.reshape(num_nodes, -1)
    src = np.repeat(np.arange(num_nodes), nearest.shape[1])
    dst = nearest.ravel()
    ok = (dst < num_nodes) & (dst != src)
    src, dst = src[ok], dst[ok]
    pairs = np.unique(np.stack([np.minimum(src, dst), np.maximum(src, dst)], axis=1), axis=0)
    if len(pairs):
        pairs = pairs[occupancy.segments_free(points[pairs[:, 0]], points[pairs[:, 1]])]
    # The degree cap: the longest edges first, dropped while an end has too many.
    degree = np.bincount(pairs.ravel(), minlength=num_nodes)
    if len(pairs) and degree.max() > max_degree:
        length = np.hypot(*(points[pairs[:, 1]] - points[pairs[:, 0]]).T)
        keep = np.ones(len(pairs), dtype=bool)
        for e in np.argsort(-length, kind="stable"):
            a, b = pairs[e]
            if degree[a] > max_degree or degree[b] > max_degree:
                keep[e] = False
                degree[a] -= 1
                degree[b] -= 1
        pairs = pairs[keep]
    graph = coo_matrix(
        (np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(num_nodes, num_nodes)
    )
    _, labels = connected_components(graph, directed=False)
    biggest = int(np.argmax(np.bincount(labels)))
    nodes = np.flatnonzero(labels == biggest)
    if len(nodes) < 2:
        raise ValueError(
            f"prm_radius={radius:g}: the PRM's largest component has one node; use a larger "
            "prm_radius, prm_k or prm_nodes"
        )
    index = np.full(num_nodes, -1, dtype=np.int64)
    index[nodes] = np.arange(len(nodes))
    inside = labels[pairs[:, 0]] == biggest
    edges = index[pairs[inside]]
    return WorldGraph.from_edges(
        points[nodes], edges, max_degree, occupancy, spacing=spacing or occupancy.cell
    )
