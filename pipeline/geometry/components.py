"""Connected components of undirected graphs given as edge lists: a vectorised union-find.

scipy.sparse.csgraph answers the same question but costs about 0.3 s to import on every bake.
"""

import numpy as np


def connected_components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected-component labels of an undirected graph on ``n`` nodes with edges ``a[i] - b[i]``.

    Vectorised union-find (Shiloach-Vishkin style): every round hooks the larger root of each
    edge onto the smaller one, then compresses paths by pointer jumping, so whole trees merge at
    once and the rounds are O(log n).

    Parameters
    ----------
    n : int
        Node count; nodes are 0 .. n-1.
    a, b : (e,) int
        Edge end points.

    Returns
    -------
    (n,) int64
        Each node's label: the smallest node index in its component.
    """
    label = np.arange(n, dtype=np.int64)
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    while len(a):
        ra, rb = label[a], label[b]
        split = ra != rb
        if not split.any():
            break
        a, b, ra, rb = a[split], b[split], ra[split], rb[split]
        np.minimum.at(label, np.maximum(ra, rb), np.minimum(ra, rb))  # hook roots
        while True:  # compress: every node points at its root
            nxt = label[label]
            if np.array_equal(nxt, label):
                break
            label = nxt
    return label


def face_groups(faces: np.ndarray, vertex_group: np.ndarray) -> np.ndarray:
    """Label faces connected through shared vertex groups.

    Parameters
    ----------
    faces : (m, 3) int
        Triangle vertex indices.
    vertex_group : (n,) int
        A group id per vertex (e.g. welded UV positions); faces touching one group are connected.

    Returns
    -------
    (m,) int64
        Each face's component label (the smallest face index in it).
    """
    faces = np.asarray(faces)
    m = len(faces)
    corner_node = m + np.asarray(vertex_group, dtype=np.int64)[faces].reshape(-1)
    n = m + (int(corner_node.max()) - m + 1 if m else 0)
    return connected_components(n, np.repeat(np.arange(m), 3), corner_node)[:m]
