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
