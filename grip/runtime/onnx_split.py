"""Run an ONNX graph containing one ``grip::GaussianSplat`` node with onnxruntime (torch-free).

onnxruntime has no kernel for the custom node, so the graph is split at it (DESIGN §4, §6):

    part A (graph inputs -> the node's inputs + whatever part B needs from A)
        -> grip.splat.gaussian_splat (the NumPy kernel; attributes read from the node)
        -> part B (the node's outputs + graph inputs + A tensors it needs -> graph outputs)

Both parts are cut with ``onnx.utils.Extractor`` after ``onnx.shape_inference`` (so every cut edge has
a type) and run in their own CPU InferenceSession; graph inputs a part does not use are pruned.
Graph outputs may come from either part, from the node itself, or straight from a graph input.
Control-flow subgraphs may read outer tensors (they count as inputs of their node) but the split does
not look inside them for further GaussianSplat nodes.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnx import helper, numpy_helper

from grip.errors import GripInputError
from grip.splat import ALPHA_MAX, EPS2D, NEAR, gaussian_splat

SPLAT_DOMAIN = "grip"
SPLAT_OP = "GaussianSplat"


def _subgraph_inputs(node: onnx.NodeProto) -> set[str]:
    """Outer-scope names read by the subgraphs of ``node`` (If / Loop / Scan bodies)."""
    out: set[str] = set()
    for attr in node.attribute:
        graphs = [attr.g] if attr.type == onnx.AttributeProto.GRAPH else list(attr.graphs)
        for g in graphs:
            local = {i.name for i in g.input} | {t.name for t in g.initializer}
            for n in g.node:
                local.update(n.output)
            for n in g.node:
                out.update(x for x in list(n.input) + sorted(_subgraph_inputs(n)) if x and x not in local)
    return out


def _node_inputs(node: onnx.NodeProto) -> list[str]:
    return [x for x in node.input if x] + sorted(_subgraph_inputs(node) - set(node.input))


def _dedupe(names: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(names))


class SplitSession:
    """onnxruntime session for a graph with exactly one grip::GaussianSplat node.

    ``SplitSession(path_or_model).run(feeds)`` returns the graph outputs (a list, in graph order) like
    ``InferenceSession.run(None, feeds)``; ``timings`` holds the last run's milliseconds per stage
    (``part_a``, ``splat``, ``part_b``, ``total`` and ``overhead`` = total minus the three).
    """

    def __init__(
        self,
        model: str | Path | onnx.ModelProto,
        *,
        intra_op_num_threads: int | None = None,
        providers: list[str] | None = None,
    ) -> None:
        source = str(model) if isinstance(model, (str, Path)) else "onnx model"
        self._source = source
        try:
            proto = onnx.load(str(model)) if isinstance(model, (str, Path)) else model
        except Exception as exc:  # noqa: BLE001 - any parse failure is bad input
            raise GripInputError(source, f"cannot read ONNX model: {exc}") from exc
        graph = proto.graph
        found = [n for n in graph.node if n.op_type == SPLAT_OP and n.domain == SPLAT_DOMAIN]
        if len(found) != 1:
            raise GripInputError(
                source, f"expected exactly one {SPLAT_DOMAIN}::{SPLAT_OP} node, found {len(found)}"
            )
        node = found[0]
        if len([x for x in node.input]) != 6 or not all(node.input):
            raise GripInputError(source, f"{SPLAT_OP} node needs 6 inputs, got {list(node.input)}")
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        if "height" not in attrs or "width" not in attrs:
            raise GripInputError(source, f"{SPLAT_OP} node lacks the height/width attributes")
        self.height = int(attrs["height"])
        self.width = int(attrs["width"])
        self.near = float(attrs.get("near", NEAR))
        self.eps2d = float(attrs.get("eps2d", EPS2D))
        self.alpha_max = float(attrs.get("alpha_max", ALPHA_MAX))

        inferred = onnx.shape_inference.infer_shapes(proto)
        node = next(n for n in inferred.graph.node if n.op_type == SPLAT_OP and n.domain == SPLAT_DOMAIN)
        self._add_splat_output_types(inferred, node)
        self._split(inferred, node, source)
        self._make_sessions(inferred, intra_op_num_threads, providers or ["CPUExecutionProvider"])
        self.timings: dict[str, float] = {}

    # ------------------------------------------------------------------ construction
    def _add_splat_output_types(self, model: onnx.ModelProto, node: onnx.NodeProto) -> None:
        """Give the node's outputs a value_info (type and shape) where the exporter did not."""
        g = model.graph
        known = {v.name: v for v in list(g.value_info) + list(g.input) + list(g.output)}
        feat_vi = known.get(node.input[3])
        elem = onnx.TensorProto.FLOAT
        c_dim: int | str = "C"
        if feat_vi is not None and feat_vi.type.tensor_type.elem_type:
            elem = feat_vi.type.tensor_type.elem_type
            dims = feat_vi.type.tensor_type.shape.dim
            if len(dims) == 2 and dims[1].HasField("dim_value"):
                c_dim = dims[1].dim_value
        for name in node.input[3:4]:
            for init in g.initializer:
                if init.name == name:
                    elem = init.data_type
                    c_dim = int(init.dims[1])
        self._out_dtype = helper.tensor_dtype_to_np_dtype(elem)
        shapes = [[c_dim, self.height, self.width], [self.height, self.width]]
        for name, shape in zip(node.output, shapes):
            if name and (name not in known or not known[name].type.tensor_type.elem_type):
                g.value_info.append(helper.make_tensor_value_info(name, elem, shape))

    def _split(self, model: onnx.ModelProto, node: onnx.NodeProto, source: str) -> None:
        g = model.graph
        nodes = list(g.node)
        splat_idx = next(i for i, n in enumerate(nodes) if n.op_type == SPLAT_OP and n.domain == SPLAT_DOMAIN)
        producer = {o: i for i, n in enumerate(nodes) for o in n.output if o}
        self._constants = {t.name: numpy_helper.to_array(t) for t in g.initializer}
        graph_inputs = [i.name for i in g.input if i.name not in self._constants]
        self.input_names = graph_inputs
        self.output_names = [o.name for o in g.output]
        splat_out = [o for o in node.output if o]

        def ancestors(names: Iterable[str], stop: set[str]) -> set[int]:
            seen: set[int] = set()
            stack = [n for n in names if n not in stop]
            while stack:
                name = stack.pop()
                i = producer.get(name)
                if i is None or i in seen:
                    continue
                seen.add(i)
                stack.extend(x for x in _node_inputs(nodes[i]) if x not in stop)
            return seen

        a_nodes = ancestors(node.input, set())
        b_nodes = ancestors(self.output_names, set(splat_out)) - a_nodes - {splat_idx}
        if splat_idx in a_nodes:
            raise GripInputError(source, f"{SPLAT_OP} node feeds its own inputs")

        def produced_by(idx: set[int]) -> set[str]:
            return {o for i in idx for o in nodes[i].output if o}

        a_made, b_made = produced_by(a_nodes), produced_by(b_nodes)
        b_reads = _dedupe(x for i in sorted(b_nodes) for x in _node_inputs(nodes[i]))
        b_in = [x for x in b_reads if x not in b_made and x not in self._constants]
        a_reads = _dedupe(x for i in sorted(a_nodes) for x in _node_inputs(nodes[i]))
        self._a_inputs = [x for x in a_reads if x in graph_inputs]
        self._a_outputs = _dedupe(
            [x for x in node.input if x in a_made]
            + [x for x in b_in if x in a_made]
            + [x for x in self.output_names if x in a_made]
        )
        self._b_inputs = b_in
        self._b_outputs = [x for x in self.output_names if x in b_made]
        self._splat_inputs = list(node.input)
        self._splat_outputs = list(node.output)
        self._needed_feeds = _dedupe(
            self._a_inputs
            + [x for x in node.input if x in graph_inputs]
            + [x for x in b_in if x in graph_inputs]
            + [x for x in self.output_names if x in graph_inputs]
        )
        missing = [
            x for x in node.input if x not in a_made and x not in graph_inputs and x not in self._constants
        ]
        if missing:
            raise GripInputError(source, f"{SPLAT_OP} inputs {missing} are produced by no node or input")

    def _make_sessions(self, model: onnx.ModelProto, threads: int | None, providers: list[str]) -> None:
        opts = ort.SessionOptions()
        opts.log_severity_level = 3
        # NumPy runs between the parts: no spin-waiting (grip.runtime.engine.session_options)
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        if threads is not None:
            opts.intra_op_num_threads = int(threads)
        extractor = onnx.utils.Extractor(model)
        self.part_a = self.part_b = None
        self._sess_a = self._sess_b = None
        try:
            if self._a_outputs:
                self.part_a = extractor.extract_model(self._a_inputs, self._a_outputs)
                self._sess_a = ort.InferenceSession(
                    self.part_a.SerializeToString(), opts, providers=providers
                )
            if self._b_outputs:
                self.part_b = extractor.extract_model(self._b_inputs, self._b_outputs)
                self._sess_b = ort.InferenceSession(
                    self.part_b.SerializeToString(), opts, providers=providers
                )
        except Exception as exc:  # noqa: BLE001 - onnxruntime's load errors have no common type
            raise GripInputError(
                self._source, f"onnxruntime cannot load the graph: {exc}", field="onnx"
            ) from None

    # ------------------------------------------------------------------ running
    def run(self, feeds: Mapping[str, np.ndarray], output_names: list[str] | None = None) -> list[np.ndarray]:
        """Run the whole graph: part A in onnxruntime, the NumPy splat, part B; returns the requested
        (default: all) graph outputs in order (and keeps the timings in ``self.timings``). Raises
        GripInputError for a missing feed."""
        result, self.timings = self.run_with_timings(feeds, output_names)
        return result

    def run_with_timings(
        self, feeds: Mapping[str, np.ndarray], output_names: list[str] | None = None
    ) -> tuple[list[np.ndarray], dict[str, float]]:
        """:meth:`run` returning (outputs, timings ms) and keeping no state: safe to call from several
        threads at once (onnxruntime sessions are)."""
        t0 = time.perf_counter()
        missing = [x for x in self._needed_feeds if x not in feeds]
        if missing:
            raise GripInputError("onnx feeds", f"missing graph input(s) {missing}", field="inputs")
        env: dict[str, np.ndarray] = dict(self._constants)
        env.update(feeds)
        ta = tb = 0.0
        if self._sess_a is not None:
            a_feeds = {x: env[x] for x in self._a_inputs}
            t = time.perf_counter()
            outs = self._sess_a.run(self._a_outputs, a_feeds)
            ta = time.perf_counter() - t
            env.update(zip(self._a_outputs, outs))
        args = [env[x] for x in self._splat_inputs]
        t = time.perf_counter()
        feat, alpha = gaussian_splat(
            *args, self.height, self.width, near=self.near, eps2d=self.eps2d, alpha_max=self.alpha_max
        )
        tk = time.perf_counter() - t
        for name, val in zip(self._splat_outputs, (feat, alpha)):
            if name:
                env[name] = val.astype(self._out_dtype, copy=False)
        if self._sess_b is not None:
            b_feeds = {x: env[x] for x in self._b_inputs}
            t = time.perf_counter()
            outs = self._sess_b.run(self._b_outputs, b_feeds)
            tb = time.perf_counter() - t
            env.update(zip(self._b_outputs, outs))
        names = self.output_names if output_names is None else output_names
        result = [env[x] for x in names]
        total = time.perf_counter() - t0
        timings = {
            "part_a": ta * 1e3,
            "splat": tk * 1e3,
            "part_b": tb * 1e3,
            "total": total * 1e3,
            "overhead": (total - ta - tk - tb) * 1e3,
        }
        return result, timings
