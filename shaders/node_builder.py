"""Shader-node arithmetic from Python expressions, for transcribing the OSL into a node group.

``NodeBuilder`` adds Math / Vector Math nodes to a node tree and links their
inputs (a socket or a constant); ``Scalar`` wraps a float socket (or a float)
with Python's operators, so ``(a * b).sqrt()`` adds a Multiply and a Square Root node.
"""
from __future__ import annotations

import math

import bpy


class NodeBuilder:
    """Math/Vector Math nodes from Python expressions: keeps the group readable."""

    def __init__(self, tree):
        self.tree = tree
        self.count = 0

    def node(self, kind, **props):
        node = self.tree.nodes.new(kind)
        for key, value in props.items():
            setattr(node, key, value)
        node.location = (200 + 170 * (self.count // 14), -120 * (self.count % 14))
        self.count += 1
        return node

    def link(self, value, socket):
        if isinstance(value, bpy.types.NodeSocket):
            self.tree.links.new(value, socket)
        else:
            socket.default_value = value

    def math(self, op, *args):
        node = self.node("ShaderNodeMath", operation=op)
        for socket, value in zip(node.inputs, args):
            self.link(value, socket)
        return node.outputs[0]

    def vmath(self, op, *args, output=0):
        node = self.node("ShaderNodeVectorMath", operation=op)
        for socket, value in zip([s for s in node.inputs if s.enabled], args):
            self.link(value, socket)
        return node.outputs[output]

    def add(self, a, b): return self.math("ADD", a, b)
    def sub(self, a, b): return self.math("SUBTRACT", a, b)
    def mul(self, a, b): return self.math("MULTIPLY", a, b)
    def clamp(self, x, lo, hi): return self.math("MINIMUM", self.math("MAXIMUM", x, lo), hi)
    def dot(self, a, b): return self.vmath("DOT_PRODUCT", a, b, output=1)
    def scale(self, v, s):
        node = self.node("ShaderNodeVectorMath", operation="SCALE")
        self.link(v, node.inputs[0])
        self.link(s, node.inputs["Scale"])
        return node.outputs[0]

    def combine(self, x, y, z):
        node = self.node("ShaderNodeCombineXYZ")
        for socket, value in zip(node.inputs, (x, y, z)):
            self.link(value, socket)
        return node.outputs[0]

    def separate(self, v):
        node = self.node("ShaderNodeSeparateXYZ")
        self.link(v, node.inputs[0])
        return node.outputs[0], node.outputs[1], node.outputs[2]


class Scalar:
    """A scalar node socket (or float) with Python operators, for transcribing the OSL."""

    def __init__(self, b, value):
        self.b, self.v = b, value.v if isinstance(value, Scalar) else value

    def _op(self, op, *others):
        return Scalar(self.b, self.b.math(op, self.v, *[o.v if isinstance(o, Scalar) else o for o in others]))

    def _rop(self, op, other):
        return Scalar(self.b, self.b.math(op, other, self.v))

    def __add__(self, o): return self._op("ADD", o)
    def __radd__(self, o): return self._rop("ADD", o)
    def __sub__(self, o): return self._op("SUBTRACT", o)
    def __rsub__(self, o): return self._rop("SUBTRACT", o)
    def __mul__(self, o): return self._op("MULTIPLY", o)
    def __rmul__(self, o): return self._rop("MULTIPLY", o)
    def __truediv__(self, o): return self._op("DIVIDE", o)
    def __rtruediv__(self, o): return self._rop("DIVIDE", o)
    def __neg__(self): return self._op("MULTIPLY", -1.0)
    def f(self, op, *others): return self._op(op, *others)
    def sqrt(self): return self._op("SQRT")
    def sq(self): return self._op("MULTIPLY", self)
    def max(self, o): return self._op("MAXIMUM", o)
    def min(self, o): return self._op("MINIMUM", o)
    def clamp(self, lo, hi): return self.max(lo).min(hi)
    def abs(self): return self._op("ABSOLUTE")
    def exp(self): return self._op("EXPONENT")
    def log(self): return self._op("LOGARITHM", math.e)
    def sin(self): return self._op("SINE")
    def cos(self): return self._op("COSINE")
    def asin(self): return self.clamp(-1.0, 1.0)._op("ARCSINE")
    def lt(self, o): return self._op("LESS_THAN", o)  # 1.0 where self < o

    def where(self, a, b):
        """self (0 or 1) ? a : b."""
        return self * a + (1.0 - self) * b


def new_socket(group, name, in_out, socket_type, default=None, min_value=None, max_value=None, description=""):
    """A node group interface socket with its default and range (None: Blender's)."""
    socket = group.interface.new_socket(name, in_out=in_out, socket_type=socket_type, description=description)
    if default is not None:
        socket.default_value = default
    if min_value is not None:
        socket.min_value = min_value
    if max_value is not None:
        socket.max_value = max_value
    return socket


class Vec:
    """A vector node socket (or a 3-tuple) with Python operators: Vector Math nodes."""

    def __init__(self, b, value):
        self.b = b
        self.v = value.v if isinstance(value, Vec) else value
        self._xyz = None

    @staticmethod
    def _raw(value):
        return value.v if isinstance(value, (Vec, Scalar)) else value

    def __add__(self, o): return Vec(self.b, self.b.vmath("ADD", self.v, self._raw(o)))
    def __sub__(self, o): return Vec(self.b, self.b.vmath("SUBTRACT", self.v, self._raw(o)))
    def __mul__(self, s): return Vec(self.b, self.b.scale(self.v, self._raw(s)))
    __rmul__ = __mul__
    def __neg__(self): return self * -1.0
    def dot(self, o): return Scalar(self.b, self.b.dot(self.v, self._raw(o)))
    def cross(self, o): return Vec(self.b, self.b.vmath("CROSS_PRODUCT", self.v, self._raw(o)))
    def normalize(self): return Vec(self.b, self.b.vmath("NORMALIZE", self.v))
    def length(self): return Scalar(self.b, self.b.vmath("LENGTH", self.v, output=1))

    def xyz(self):
        """The components as Scalars (one Separate XYZ node, shared)."""
        if self._xyz is None:
            self._xyz = tuple(Scalar(self.b, c) for c in self.b.separate(self.v))
        return self._xyz

    @classmethod
    def of(cls, b, x, y, z):
        return cls(b, b.combine(*(Vec._raw(c) for c in (x, y, z))))

    def where(self, flag, other):
        """flag (a 0 or 1 Scalar) ? self : other."""
        return self * flag + Vec(self.b, other) * (1.0 - flag)


def versioned_group(name, version):
    """(the shader node group ``name``, True) where its "woodscan_version" is ``version``; otherwise
    (that group, made if missing, emptied and stamped with ``version``, False)."""
    group = bpy.data.node_groups.get(name)
    if group is not None and group.get("woodscan_version") == version:
        return group, True
    if group is None:
        group = bpy.data.node_groups.new(name, "ShaderNodeTree")
    group.nodes.clear()
    group.interface.clear()
    group["woodscan_version"] = version
    return group, False


def subgroup(name, version, inputs, outputs, body):
    """The node group ``name`` (rebuilt when its "woodscan_version" is not ``version``), for a piece of
    arithmetic used many times (node trees of thousands of nodes take minutes to build: Blender's node
    creation grows faster than linearly). inputs, outputs: [(name, "NodeSocketFloat" | "NodeSocketVector")];
    body(builder, {input name: Scalar | Vec}) returns {output name: Scalar | Vec}."""
    group, current = versioned_group(name, version)
    if current:
        return group
    for in_out, sockets in (("INPUT", inputs), ("OUTPUT", outputs)):
        for socket_name, socket_type in sockets:
            group.interface.new_socket(socket_name, in_out=in_out, socket_type=socket_type)
    b = NodeBuilder(group)
    group_in = b.node("NodeGroupInput")
    group_out = b.node("NodeGroupOutput")
    values = {n: (Vec if t == "NodeSocketVector" else Scalar)(b, group_in.outputs[n]) for n, t in inputs}
    results = body(b, values)
    for socket_name, _ in outputs:
        b.link(Vec._raw(results[socket_name]), group_out.inputs[socket_name])
    return group


def call(b, group, **values):
    """A Group node of ``group`` in ``b``'s tree, its inputs linked to ``values``: {output name: Scalar | Vec}."""
    node = b.node("ShaderNodeGroup")
    node.node_tree = group
    for socket_name, value in values.items():
        b.link(Vec._raw(value), node.inputs[socket_name])
    return {s.name: (Vec if s.type == "VECTOR" else Scalar)(b, s) for s in node.outputs}
