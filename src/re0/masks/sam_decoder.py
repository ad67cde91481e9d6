"""Load-time edits of a SAM ONNX prompt decoder (used by the ``sam`` provider).

The stock export decodes prompts for one full 64 x 64 embedding and picks one mask.
:func:`build_window_decoder` makes it run on an embedding window with prompt batches
and return every mask token; :func:`share_prompt_independent` then computes the part
of the graph that does not depend on the prompts once per call instead of once per
prompt. Neither edit touches a weight; both leave the outputs bit for bit the same.
"""

from __future__ import annotations

from typing import Any

from re0.scene.types import SceneError

#: Element-wise and matrix ops that broadcast a batch-1 operand over a batch-B one.
_BROADCASTING = frozenset({"Add", "Sub", "Mul", "Div", "MatMul"})


def _tensor_dims(t: Any) -> tuple[int, ...]:
    return tuple(int(d) for d in t.dims)


def build_window_decoder(model_bytes: bytes, share: bool = True, check: bool = False) -> bytes:
    """Edit a SAM ONNX decoder so it runs on embedding windows and prompt batches.

    Three changes, none to the weights:

    - the constant 64 x 64 x 2 dense positional grid becomes the input ``pe_grid``, so
      ``image_embeddings`` may be any ``h x w`` window (the decoder's reshapes follow the
      embedding's shape);
    - the batch dimension of the prompt inputs is made symbolic (the traced graph already
      repeats the embedding per prompt);
    - the outputs become ``all_masks`` (B x 4 x 4h x 4w low-res logits of all mask
      tokens) and ``all_iou`` (B x 4), tapped before the export's single-mask
      selection; the upsampling to ``orig_im_size`` is pruned (done per tile instead);
    - the prompt-independent start of the transformer runs once per call, not once
      per prompt (:func:`share_prompt_independent`).

    Parameters
    ----------
    model_bytes : bytes
        The serialized decoder (SAM's ``SamOnnxModel`` export, single- or multimask).
    share : bool
        Apply :func:`share_prompt_independent` (same outputs, faster); ``False`` is
        for tests and comparisons.
    check : bool
        Run the shared and the plain graph on a small random input and keep the plain
        one unless they agree (for exports other than the tested registry model, whose
        structure the sharing pass has not seen).

    Returns
    -------
    bytes
        The edited model.

    Raises
    ------
    SceneError
        If the graph lacks the expected structure.
    """
    import onnx
    from onnx import TensorProto, helper

    model = onnx.load_from_string(model_bytes)
    g = model.graph
    producer = {o: n for n in g.node for o in n.output}

    grid_node = None
    for n in g.node:
        if (
            n.op_type == "Constant"
            and n.attribute
            and _tensor_dims(n.attribute[0].t) == (64, 64, 2)
        ):
            grid_node = n
            break
    if grid_node is None:
        raise SceneError("sam decoder: no 64x64x2 positional grid constant; not a SAM export")
    grid_out = grid_node.output[0]
    g.node.remove(grid_node)
    g.node.insert(0, helper.make_node("Identity", ["pe_grid"], [grid_out], name="pe_grid_in"))
    g.input.append(helper.make_tensor_value_info("pe_grid", TensorProto.FLOAT, ["h", "w", 2]))

    argmax = [n for n in g.node if n.op_type == "ArgMax"]
    if argmax:
        # Single-mask export: score = iou + reweight * (num_points - 2.5); argmax picks
        # a token. Tap the IoU head output and the Flatten input of the other Gather.
        add = producer[argmax[0].input[0]]
        iou_name = next(
            i for i in add.input if producer.get(i) is not None and producer[i].op_type == "Gemm"
        )
        flat_inputs = [n.input[0] for n in g.node if n.op_type == "Flatten"]
        masks_candidates = [i for i in flat_inputs if i != iou_name]
        if len(masks_candidates) != 1:
            raise SceneError("sam decoder: cannot find the multimask logits before selection")
        masks_name = masks_candidates[0]
    else:
        masks_name, iou_name = "low_res_masks", "iou_predictions"

    for inp in g.input:
        dims = inp.type.tensor_type.shape.dim
        if inp.name in ("point_coords", "point_labels", "image_embeddings", "mask_input"):
            dims[0].dim_param = "B"
        if inp.name == "image_embeddings":
            dims[2].dim_param, dims[3].dim_param = "h", "w"
        if inp.name == "mask_input":
            dims[2].dim_param, dims[3].dim_param = "mh", "mw"
    del g.value_info[:]
    del g.output[:]
    g.node.extend(
        [
            helper.make_node("Identity", [masks_name], ["all_masks"], name="all_masks_out"),
            helper.make_node("Identity", [iou_name], ["all_iou"], name="all_iou_out"),
        ]
    )
    g.output.extend(
        [
            helper.make_tensor_value_info("all_masks", TensorProto.FLOAT, None),
            helper.make_tensor_value_info("all_iou", TensorProto.FLOAT, None),
        ]
    )
    inputs = [i.name for i in g.input if i.name != "orig_im_size"]
    # Prune what no longer feeds the outputs (the Resize to orig_im_size and its input;
    # after sharing, the per-prompt copies of the shared nodes).
    from onnx.utils import Extractor

    def pruned(m: Any) -> bytes:
        sub = Extractor(m).extract_model(inputs, ["all_masks", "all_iou"])
        return bytes(sub.SerializeToString())

    if not share:
        return pruned(model)
    plain = pruned(model) if check else b""  # before the in-place edit
    share_prompt_independent(model)
    shared = pruned(model)
    return plain if check and not outputs_agree(plain, shared) else shared


def outputs_agree(a: bytes, b: bytes, atol: float = 1e-4) -> bool:
    """Whether two window decoders give the same outputs on a small random input
    (3 prompts, a 4 x 5 window); an error in either counts as disagreement."""
    import numpy as np
    import onnxruntime as ort

    rng = np.random.default_rng(0)
    h, w, n = 4, 5, 3
    feeds = {
        "image_embeddings": (0.3 * rng.standard_normal((1, 256, h, w))).astype(np.float32),
        "point_coords": rng.uniform(0, 16 * min(h, w), (n, 2, 2)).astype(np.float32),
        "point_labels": np.tile(np.array([[1.0, -1.0]], np.float32), (n, 1)),
        "mask_input": np.zeros((1, 1, 4 * h, 4 * w), np.float32),
        "has_mask_input": np.zeros(1, np.float32),
        "pe_grid": rng.uniform(0, 1, (h, w, 2)).astype(np.float32),
    }
    try:
        outs = []
        for m in (a, b):
            sess = ort.InferenceSession(m, providers=["CPUExecutionProvider"])
            names = {i.name for i in sess.get_inputs()}
            fed = {k: v for k, v in feeds.items() if k in names}
            outs.append(sess.run(["all_masks", "all_iou"], fed))
    except Exception:  # noqa: BLE001 - any failure of the edited graph means "do not use it"
        return False
    return all(
        x.shape == y.shape and np.allclose(x, y, atol=atol) for x, y in zip(*outs, strict=True)
    )


def share_prompt_independent(model: Any) -> int:
    """Compute the decoder's prompt-independent values once per call (edits in place).

    The traced SAM decoder repeats the image embedding and its positional encoding once
    per prompt (``Tile``) before the two-way transformer, so everything computed from
    them alone (layer 0's key, value and image-query projections with their head
    reshapes: 12-15 % of the decoder's time at 20 prompts) is computed B times on equal
    data. This pass clones that sub-graph with each ``Tile`` replaced by an identity, so
    the clone runs on batch 1, and feeds the clone to the prompt-dependent nodes that
    read it: directly where they broadcast (``Add``, ``MatMul``, ...), through an
    ``Expand`` to batch B elsewhere. Shape computations keep reading the repeated
    tensors, so every reshape still sees batch B. Rows of a batched product are
    computed independently, so the outputs are bit for bit those of the original graph
    (tested); measured 175 -> 142 ms per call of 20 prompts on two cores.

    Parameters
    ----------
    model : onnx.ModelProto
        A SAM decoder graph (topologically sorted, as exported); nodes left without a
        consumer are for the caller to prune.

    Returns
    -------
    int
        How many tensors were shared (0: the graph has no repeated embedding, nothing
        changed).
    """
    import numpy as np
    from onnx import NodeProto, helper, numpy_helper

    g = model.graph
    consts = {i.name for i in g.initializer}
    consts |= {o for n in g.node if n.op_type == "Constant" for o in n.output}
    producer = {o: n for n in g.node for o in n.output}
    consumers: dict[str, list[Any]] = {}
    for n in g.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    # Forward passes in graph order (exports are topologically sorted):
    # dep: depends on a prompt, not counting a Tile's repeat count (only the batch size);
    # below: downstream of a Tile (values repeated per prompt);
    # shapey: computed from shapes alone (must keep seeing batch B).
    dep, below, shapey = {"point_coords", "point_labels"}, set(), set()
    for n in g.node:
        data = n.input[:1] if n.op_type == "Tile" else n.input
        if any(i in dep for i in data):
            dep.update(n.output)
        if n.op_type == "Tile" or any(i in below for i in n.input):
            below.update(n.output)
        ins = [i for i in n.input if i and i not in consts]
        if n.op_type == "Shape" or (ins and all(i in shapey for i in ins)):
            shapey.update(n.output)

    def feeds_prompts(t: str) -> list[Any]:
        return [c for c in consumers.get(t, []) if any(o in dep for o in c.output)]

    front = [
        t
        for n in g.node
        for t in n.output
        if t in below and t not in dep and t not in shapey and feeds_prompts(t)
    ]
    if not front:
        return 0
    clone: set[str] = set()
    stack = list(front)
    while stack:
        t = stack.pop()
        if t in clone or t not in below:
            continue
        clone.add(t)
        stack.extend(producer[t].input)
    ren = {t: t + "__b1" for t in clone}
    after: dict[str, list[Any]] = {}  # first output of a node -> nodes to insert after it
    for n in g.node:
        if not any(o in clone for o in n.output):
            continue
        if n.op_type == "Tile":
            c = helper.make_node("Identity", [n.input[0]], [ren[n.output[0]]])
        else:
            c = NodeProto()
            c.CopyFrom(n)
            del c.input[:], c.output[:]
            c.input.extend(ren.get(i, i) for i in n.input)
            c.output.extend(ren.get(o, o) for o in n.output)
        c.name = n.name + "__b1"
        after.setdefault(n.output[0], []).append(c)
    # Shape + Slice rather than Shape's start/end attributes (opset 15), so that older
    # exports (opset 11+) take the edit too.
    g.initializer.extend(
        [
            numpy_helper.from_array(np.array([v], dtype=np.int64), name)
            for name, v in (("__zero", 0), ("__one", 1), ("__end", np.iinfo(np.int64).max))
        ]
    )
    first = [
        helper.make_node("Shape", ["point_coords"], ["__coords_shape"]),
        helper.make_node("Slice", ["__coords_shape", "__zero", "__one"], ["__batch"]),
    ]
    for t in front:
        users = feeds_prompts(t)
        src = ren[t]
        if any(u.op_type not in _BROADCASTING for u in users):
            # Expand the batch-1 value to (B, ...) for ops that do not broadcast.
            src = t + "__bB"
            after[producer[t].output[0]].extend(
                [
                    helper.make_node("Shape", [ren[t]], [t + "__shape"]),
                    helper.make_node("Slice", [t + "__shape", "__one", "__end"], [t + "__rest"]),
                    helper.make_node("Concat", ["__batch", t + "__rest"], [t + "__to"], axis=0),
                    helper.make_node("Expand", [ren[t], t + "__to"], [src]),
                ]
            )
        for u in users:
            for k, i in enumerate(u.input):
                if i == t:
                    u.input[k] = src
    # Each clone right after its original keeps the node list topologically sorted.
    nodes = list(first)
    for n in g.node:
        nodes.append(n)
        nodes.extend(after.get(n.output[0], []))
    del g.node[:]
    g.node.extend(nodes)
    return len(front)
