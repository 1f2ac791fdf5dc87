"""Colour-tree helpers of golden.py: validation, evaluation (per image and per pixel), the exact
INTER_AREA reference, and the hand-made and random trees the golden cases use. numpy only."""

import numpy as np

CHANNELS = {"h": 0, "s": 1, "v": 2}


def validate_tree(tree):
    nodes = tree["nodes"]
    assert 1 <= len(nodes) <= 63, tree["name"]
    for nd in nodes:
        if "line" in nd:
            assert set(nd) == {"line"} and isinstance(nd["line"], bool)
        else:
            assert set(nd) == {"channel", "le", "left", "right"}, nd
            assert nd["channel"] in CHANNELS and 0 <= nd["le"] <= 255
            assert 0 <= nd["left"] < len(nodes) and 0 <= nd["right"] < len(nodes)
            assert nd["left"] <= 255 and nd["right"] <= 255
    # must be a tree reachable from 0 without cycles
    seen, stack = set(), [0]
    while stack:
        n = stack.pop()
        assert n not in seen, f"{tree['name']}: node {n} reached twice"
        seen.add(n)
        if "line" not in nodes[n]:
            stack += [nodes[n]["left"], nodes[n]["right"]]


def tree_depth(tree, n=0):
    nd = tree["nodes"][n]
    if "line" in nd:
        return 0
    return 1 + max(tree_depth(tree, nd["left"]), tree_depth(tree, nd["right"]))


def eval_tree(tree, hsv):
    """Vectorised: every pixel walks from node 0; value <= le goes left."""
    nodes = tree["nodes"]
    idx = np.zeros(hsv.shape[:2], np.int32)
    for _ in range(len(nodes) + 1):
        moved = False
        new = idx.copy()
        for n, nd in enumerate(nodes):
            if "line" in nd:
                continue
            sel = idx == n
            if not sel.any():
                continue
            moved = True
            left = hsv[..., CHANNELS[nd["channel"]]] <= nd["le"]
            new[sel & left] = nd["left"]
            new[sel & ~left] = nd["right"]
        idx = new
        if not moved:
            break
    else:
        raise AssertionError("tree walk did not terminate")
    lut = np.array([255 if nd.get("line") else 0 for nd in nodes], np.uint8)
    assert all("line" in nodes[i] for i in np.unique(idx))
    return lut[idx]


def eval_tree_pixel(tree, px):
    n = 0
    while "line" not in tree["nodes"][n]:
        nd = tree["nodes"][n]
        n = nd["left"] if int(px[CHANNELS[nd["channel"]]]) <= nd["le"] else nd["right"]
    return 255 if tree["nodes"][n]["line"] else 0


def area_exact(mask, gw, gh):
    """Exact rational INTER_AREA means: returns (S, N) with mean = 255 * S / N (integers)."""
    hh, ww = mask.shape

    def weights(src, dst):
        a = np.zeros((dst, src), np.int64)
        for i in range(src):
            lo, hi = i * dst, (i + 1) * dst
            for j in range(lo // src, min(dst, (hi + src - 1) // src)):
                a[j, i] = max(0, min(hi, (j + 1) * src) - max(lo, j * src))
        return a

    ax, ay = weights(ww, gw), weights(hh, gh)
    s = ay @ (mask // 255).astype(np.int64) @ ax.T
    return s, ww * hh


# --------------------------------------------------------------------------- trees

def leaf(v):
    return {"line": bool(v)}


def split(ch, le, left, right):
    return {"channel": ch, "le": int(le), "left": int(left), "right": int(right)}


def hand_trees():
    t = {}
    # racingrobot: the line is strongly saturated (S ~100..255 at the labelled points,
    # floor median ~40) and bright (V ~90..190); the greenish wall/text above the floor is
    # saturated too but dark (V ~10..80).  => line iff S > 90 and V > 85.
    t["rr_line"] = {"name": "rr_line", "nodes": [
        split("s", 90, 1, 2), leaf(False),
        split("v", 85, 3, 4), leaf(False), leaf(True)]}
    # r2d2: V is bimodal (tape ~40..100, floor ~120..240), valley ~110; S is always low.
    # => line iff V <= 110 and S <= 60.
    t["r2d2_dark"] = {"name": "r2d2_dark", "nodes": [
        split("v", 110, 1, 2),
        split("s", 60, 3, 4), leaf(False), leaf(True), leaf(False)]}
    # the example tree of the format description (blue line: H > 97 and V > 60)
    t["blue"] = {"name": "blue", "nodes": [
        split("h", 97, 1, 2), leaf(False),
        split("v", 60, 3, 4), leaf(False), leaf(True)]}
    # magenta line on a grey/brown floor: 140 < H <= 170, S > 80 (depth 3)
    t["magenta"] = {"name": "magenta", "nodes": [
        split("h", 140, 1, 2), leaf(False),
        split("h", 170, 3, 4),
        split("s", 80, 5, 6), leaf(False), leaf(False), leaf(True)]}
    # two-colour patterns: red (H ~0, V 200) vs blue (H ~120): line iff H > 60
    t["pattern_hue"] = {"name": "pattern_hue", "nodes": [
        split("h", 60, 1, 2), leaf(False), leaf(True)]}
    # edge thresholds: h <= 179 always true, v <= 255 always true, s <= 0 (exact greys),
    # h <= 0, unreachable leaves, children listed before their parent
    t["edges"] = {"name": "edges", "nodes": [
        split("h", 179, 5, 1),          # 0: always left -> 5
        leaf(True),                     # 1: unreachable
        split("v", 127, 3, 4),          # 2: greys: dark are line
        leaf(True), leaf(False),        # 3, 4
        split("s", 0, 2, 6),            # 5: exact greys -> 2
        split("v", 255, 7, 14),         # 6: always left -> 7
        split("h", 0, 8, 9),            # 7: H == 0 (reds) not line
        leaf(False),                    # 8
        split("s", 255, 10, 11),        # 9: always left -> 10
        split("h", 89, 12, 13),         # 10
        leaf(True),                     # 11: unreachable
        leaf(True), leaf(False),        # 12, 13
        leaf(True)]}                    # 14: unreachable
    return t


def random_tree(name, rng, depth, full, order, quantiles):
    """Random tree, `depth` splits on its longest path (root is always a split).
    Thresholds are quantiles of the pooled HSV values of the synthetic frames so that
    masks are mixed.  order: bfs | dfs | shuffled (node 0 stays the root)."""

    def build(d):
        if d == depth or (not full and d > 0 and rng.random() < 0.3):
            return None
        ch = "hsv"[rng.integers(3)]
        q = quantiles[ch]
        le = int(q[rng.integers(15, 86)])
        return [ch, le, build(d + 1), build(d + 1)]

    root = build(0)
    # ensure the requested depth is reached along the leftmost path
    def force(node, d):
        if d == depth - 1:
            return
        if node[2] is None:
            ch = "hsv"[rng.integers(3)]
            node[2] = [ch, int(quantiles[ch][rng.integers(15, 86)]), None, None]
        force(node[2], d + 1)
    force(root, 0)

    # flatten to a list of abstract nodes
    flat, kids = [], {}
    def visit_dfs(node):
        my = len(flat)
        flat.append(node)
        if node is not None and not isinstance(node, bool):
            l = visit_dfs(node[2]) if node[2] is not None else new_leaf(node, 0)
            r = visit_dfs(node[3]) if node[3] is not None else new_leaf(node, 1)
            kids[my] = (l, r)
        return my

    def new_leaf(parent, side):
        flat.append(True)
        return len(flat) - 1

    visit_dfs(root)
    # leaf labels: random, but two sibling leaves always differ
    labels = {}
    for p, (l, r) in kids.items():
        ll, rl = flat[l] is True, flat[r] is True
        if ll and rl:
            v = bool(rng.integers(2))
            labels[l], labels[r] = v, not v
        else:
            for c, isl in ((l, ll), (r, rl)):
                if isl:
                    labels[c] = bool(rng.integers(2))
    n = len(flat)
    if order == "dfs":
        perm = list(range(n))
    elif order == "bfs":
        perm, queue = [], [0]
        while queue:
            x = queue.pop(0)
            perm.append(x)
            if x in kids:
                queue += list(kids[x])
    elif order == "shuffled":
        rest = list(range(1, n))
        rng.shuffle(rest)
        perm = [0] + rest
    else:
        raise ValueError(order)
    newidx = {old: new for new, old in enumerate(perm)}
    nodes = []
    for old in perm:
        if old in kids:
            ch, le = flat[old][0], flat[old][1]
            l, r = kids[old]
            nodes.append(split(ch, le, newidx[l], newidx[r]))
        else:
            nodes.append(leaf(labels[old]))
    t = {"name": name, "nodes": nodes}
    validate_tree(t)
    assert tree_depth(t) == depth, (name, tree_depth(t), depth)
    return t
