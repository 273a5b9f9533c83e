"""The RAPID subset the robot twin runs: the language of the spray module spray_module.py writes.

The twin's LOADMOD parses a module with ``parse_module`` (the controller's syntax and reference check:
anything outside the subset is refused as ``RapidError`` naming the file, line and what it found), and
RUN executes one of its parameterless routines with ``run_routine``, which returns the routine's motion
and I/O instructions in program order (the subset has no inputs, waits or sensors, so a routine's
instructions do not depend on the robot: evaluating them before the robot moves gives what RAPID's
program pointer gives with prefetch).

The subset:
- ``MODULE name`` ... ``ENDMODULE``; ``!`` comments.
- Data: ``CONST``/``VAR``/``PERS`` of ``num``, ``bool``, ``robtarget``, ``tooldata``, ``speeddata``,
  ``zonedata``, ``triggdata``, scalars or one-dimensional arrays ``name{n}``, with aggregate values
  (``[...]``); predefined ``v5`` .. ``v7000``, ``vmax``, ``fine``, ``z0`` .. ``z200``, ``tool0``, ``wobj0``
  and the output ``doNozzle``.
- Routines: ``PROC name()`` with local ``VAR`` declarations, ``ENDPROC``.
- Statements: assignment (also to ``speeddata`` / ``zonedata`` components, ``vPath.v_tcp := ...``), the
  compact ``IF cond statement`` and ``IF cond THEN ... [ELSE ...] ENDIF``, ``FOR i FROM a TO b DO ...
  ENDFOR``; the instructions ``ConfL \\On|\\Off``, ``SingArea \\Off|\\Wrist``, ``SetDO doNozzle, v``, ``MoveJ``
  and ``MoveL`` (``target, speed, zone, tool [\\WObj:=wobj0]``), ``TriggIO trig, 0 \\Start \\DOp:=doNozzle,
  v`` (a position trigger where the next TriggL starts) and ``TriggL target, speed, trig, zone, tool
  [\\WObj:=wobj0]``.
- Expressions: numbers, TRUE/FALSE, variables, array items, components, ``+ - * /``, comparisons
  (``= <> < > <= >=``), ``AND OR NOT``, parentheses.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from cellctl.geometry import pose_from_robtarget, quaternion_norm_error
from drivers.robot.path_motion import ZONEDATA

Array = NDArray[np.float64]
Value = float | bool | list["Value"]

MAX_INSTRUCTIONS = 200_000  # a routine that emits more is refused (a runaway loop)
MAX_STEPS = 1_000_000  # statements and loop turns a routine may evaluate (a runaway loop that emits nothing)
SIGNALS = ("doNozzle",)
TYPES = ("num", "bool", "robtarget", "tooldata", "speeddata", "zonedata", "triggdata")
COMPONENTS = {
    "speeddata": ("v_tcp", "v_ori", "v_leax", "v_reax"),
    "zonedata": ("finep", "pzone_tcp", "pzone_ori", "pzone_eax", "zone_ori", "zone_leax", "zone_reax"),
}
_SPEEDS: tuple[int, ...] = (5, 10, 20, 30, 40, 50, 60, 80, 100, 150, 200, 300, 400, 500, 600, 800, 1000, 1500)
_SPEEDS += (2000, 2500, 3000, 4000, 5000, 6000, 7000)


class RapidError(ValueError):
    """A module the subset does not accept, or a run-time error: ``file:line: what``."""

    def __init__(self, where: str, line: int, what: str) -> None:
        super().__init__(f"{where}:{line}: {what}")
        self.where, self.line, self.what = where, line, what


# ------------------------------------------------------------------ instructions a routine emits


@dataclass(frozen=True)
class Tool:
    """tooldata: the TCP in tool0 and the load (kg, centre of gravity in tool0, m)."""

    tcp_in_flange: Array
    mass_kg: float
    cog_m: tuple[float, float, float]


@dataclass(frozen=True)
class Target:
    """A robtarget: the TCP pose in wobj0 (SI) and its confdata."""

    tcp_in_base: Array
    conf: tuple[int, int, int, int]


@dataclass(frozen=True)
class MoveInstruction:
    """MoveJ / MoveL / TriggL: kind, target, v_tcp (mm/s), zone (pzone_tcp mm, 0 for fine), tool, the
    nozzle value a trigger sets where the move starts (None: no trigger), the line it comes from."""

    kind: str
    target: Target
    speed_mm_s: float
    zone_mm: float
    fine: bool
    tool: Tool
    trigger: int | None
    line: int


@dataclass(frozen=True)
class SetOutput:
    """SetDO: the output takes the value when the program pointer gets there."""

    signal: str
    value: int
    line: int


Instruction = MoveInstruction | SetOutput


# ------------------------------------------------------------------ tokens

_TOKEN = re.compile(
    r"\s*(?:(?P<comment>!.*)|(?P<num>\d+(?:\.\d*)?(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?)"
    r"|(?P<name>[A-Za-z][A-Za-z0-9_]*)|(?P<op>:=|<>|<=|>=|[\[\]{}(),;.\\=<>+\-*/:])|(?P<bad>\S))"
)


@dataclass(frozen=True)
class _Tok:
    kind: str  # num, name, op, end
    text: str
    line: int


def _tokens(text: str, where: str) -> list[_Tok]:
    out: list[_Tok] = []
    for number, line in enumerate(text.splitlines(), 1):
        for match in _TOKEN.finditer(line):
            kind = match.lastgroup
            if kind is None or kind == "comment":
                continue
            if kind == "bad":
                raise RapidError(where, number, f"unexpected character {ascii(match.group(kind))}")
            out.append(_Tok(kind, match.group(kind), number))
    out.append(_Tok("end", "", len(text.splitlines())))
    return out


# ------------------------------------------------------------------ syntax tree

Expr = tuple[object, ...]  # ("num", v) ("bool", v) ("var", name, index|None, component|None) ("op", o, a, b) ...


@dataclass
class _Decl:
    storage: str
    type: str
    name: str
    size: Expr | None
    value: Expr | None
    line: int


@dataclass
class _Stmt:
    kind: str  # assign, if, for, call
    line: int
    args: tuple[object, ...] = ()


@dataclass
class Routine:
    name: str
    local: list[_Decl]
    body: list[_Stmt]
    line: int


@dataclass
class Module:
    """A parsed module: its name, data and routines (by lower-case name, as RAPID names are)."""

    name: str
    where: str
    data: list[_Decl]
    routines: dict[str, Routine] = field(default_factory=dict)


_INSTRUCTIONS = ("ConfL", "SingArea", "SetDO", "MoveJ", "MoveL", "TriggIO", "TriggL")
_KEYWORDS = {"IF", "THEN", "ELSE", "ENDIF", "FOR", "FROM", "TO", "DO", "ENDFOR", "ENDPROC", "ENDMODULE"}


class _Parser:
    def __init__(self, text: str, where: str) -> None:
        self.where = where
        self.toks = _tokens(text, where)
        self.i = 0

    # -- helpers
    @property
    def tok(self) -> _Tok:
        return self.toks[self.i]

    def fail(self, what: str, tok: _Tok | None = None) -> RapidError:
        tok = tok or self.tok
        return RapidError(self.where, tok.line, what)

    def take(self) -> _Tok:
        tok = self.tok
        self.i += 1
        return tok

    def is_(self, text: str) -> bool:
        return self.tok.kind in ("op", "name") and self.tok.text == text

    def expect(self, text: str) -> _Tok:
        if not self.is_(text):
            found = self.tok.text or "the end of the file"
            raise self.fail(f"expected {text!r}, found {found!r}")
        return self.take()

    def name(self, what: str = "a name") -> str:
        if self.tok.kind != "name" or self.tok.text in _KEYWORDS:
            raise self.fail(f"expected {what}, found {self.tok.text or 'the end of the file'!r}")
        return self.take().text

    # -- module
    def module(self) -> Module:
        self.expect("MODULE")
        module = Module(self.name("the module's name"), self.where, [])
        while self.tok.text in ("CONST", "VAR", "PERS"):
            module.data.append(self.decl())
        while self.is_("PROC"):
            routine = self.routine()
            if routine.name.lower() in module.routines:
                raise self.fail(f"routine {routine.name} defined twice")
            module.routines[routine.name.lower()] = routine
        if not self.is_("ENDMODULE"):
            raise self.fail(f"{self.tok.text or 'the end of the file'!r} is outside the subset (expected PROC)")
        self.take()
        if self.tok.kind != "end":
            raise self.fail(f"{self.tok.text!r} after ENDMODULE")
        return module

    def decl(self) -> _Decl:
        storage = self.take()
        type_tok = self.tok
        type_name = self.name("a data type")
        if type_name not in TYPES:
            raise self.fail(f"data type {type_name!r} is outside the subset", type_tok)
        name = self.name("the data's name")
        size = None
        if self.is_("{"):
            self.take()
            size = self.expr()
            self.expect("}")
        value = None
        if self.is_(":="):
            self.take()
            value = self.value()
        elif storage.text == "CONST":
            raise self.fail(f"CONST {name} has no value")
        self.expect(";")
        return _Decl(storage.text, type_name, name, size, value, storage.line)

    def value(self) -> Expr:
        if self.is_("["):
            self.take()
            items = [self.value()]
            while self.is_(","):
                self.take()
                items.append(self.value())
            self.expect("]")
            return ("agg", tuple(items))
        return self.expr()

    def routine(self) -> Routine:
        line = self.expect("PROC").line
        name = self.name("the routine's name")
        self.expect("(")
        if not self.is_(")"):
            raise self.fail(f"routine {name} takes parameters: outside the subset (PROC {name}())")
        self.expect(")")
        local = []
        while self.is_("VAR") or self.is_("CONST") or self.is_("PERS"):
            if not self.is_("VAR"):
                raise self.fail(f"{self.tok.text} data inside a routine: outside the subset (VAR only)")
            local.append(self.decl())
        body = self.statements(("ENDPROC",))
        self.expect("ENDPROC")
        return Routine(name, local, body, line)

    def statements(self, until: tuple[str, ...]) -> list[_Stmt]:
        body = []
        while not any(self.is_(word) for word in until):
            if self.tok.kind == "end":
                raise self.fail(f"the file ends before {' or '.join(until)}")
            body.append(self.statement())
        return body

    def statement(self, compact: bool = False) -> _Stmt:
        tok = self.tok
        if self.is_("IF") and not compact:
            self.take()
            cond = self.expr()
            if not self.is_("THEN"):
                return _Stmt("if", tok.line, (cond, [self.statement(compact=True)], []))
            self.take()
            then = self.statements(("ELSE", "ENDIF", "ELSEIF"))
            if self.is_("ELSEIF"):
                raise self.fail("ELSEIF is outside the subset")
            other: list[_Stmt] = []
            if self.is_("ELSE"):
                self.take()
                other = self.statements(("ENDIF",))
            self.expect("ENDIF")
            return _Stmt("if", tok.line, (cond, then, other))
        if self.is_("FOR") and not compact:
            self.take()
            var = self.name("the loop variable")
            self.expect("FROM")
            start = self.expr()
            self.expect("TO")
            stop = self.expr()
            self.expect("DO")
            body = self.statements(("ENDFOR",))
            self.expect("ENDFOR")
            return _Stmt("for", tok.line, (var, start, stop, body))
        name = self.name("a statement")
        if name in _INSTRUCTIONS:
            return self.instruction(name, tok)
        if self.is_("{") or self.is_(".") or self.is_(":="):
            target = self.reference(name)
            self.expect(":=")
            value = self.expr()
            self.expect(";")
            return _Stmt("assign", tok.line, (target, value))
        raise self.fail(f"instruction {name!r} is outside the subset", tok)

    def instruction(self, name: str, tok: _Tok) -> _Stmt:
        args: list[Expr] = []
        switches: dict[str, Expr | None] = {}
        first = True
        while not self.is_(";"):
            if self.tok.kind == "end":
                raise self.fail(f"{name} is not ended by ';'")
            if self.is_("\\"):  # an optional argument: \Switch or \Name:=value, no comma before it
                self.take()
                switch = self.name("an optional argument")
                value: Expr | None = None
                if self.is_(":="):
                    self.take()
                    value = self.expr()
                switches[switch] = value
            else:
                if not first:
                    self.expect(",")
                args.append(self.expr())
            first = False
        self.expect(";")
        allowed = {
            "ConfL": ({"On", "Off"}, 0),
            "SingArea": ({"Off", "Wrist"}, 0),
            "SetDO": (set(), 2),
            "MoveJ": ({"WObj"}, 4),
            "MoveL": ({"WObj"}, 4),
            "TriggIO": ({"Start", "DOp"}, 3),
            "TriggL": ({"WObj"}, 5),
        }[name]
        names, count = allowed
        extra = set(switches) - names
        if extra:
            raise self.fail(f"{name} \\{sorted(extra)[0]} is outside the subset", tok)
        if name == "TriggIO":
            # TriggIO trig, distance \Start \DOp:=signal, value: the value follows the switch
            if "DOp" not in switches or "Start" not in switches:
                raise self.fail("TriggIO without \\Start \\DOp:=signal is outside the subset", tok)
            count = 3
        if len(args) != count:
            raise self.fail(f"{name} takes {count} arguments here, found {len(args)}", tok)
        if name in ("ConfL", "SingArea") and len(switches) != 1:
            raise self.fail(f"{name} takes one of {', '.join(sorted(names))}", tok)
        if "WObj" in switches and switches["WObj"] != ("var", "wobj0", None, None):
            raise self.fail(f"{name} \\WObj other than wobj0 is outside the subset", tok)
        return _Stmt("call", tok.line, (name, tuple(args), switches))

    def reference(self, name: str) -> Expr:
        index = None
        component = None
        if self.is_("{"):
            self.take()
            index = self.expr()
            self.expect("}")
        if self.is_("."):
            self.take()
            component = self.name("a component")
        return ("var", name, index, component)

    # -- expressions (RAPID precedence: NOT; * /; + -; comparisons; AND; OR)
    def expr(self) -> Expr:
        left = self.conjunction()
        while self.is_("OR"):
            self.take()
            left = ("op", "OR", left, self.conjunction())
        return left

    def conjunction(self) -> Expr:
        left = self.comparison()
        while self.is_("AND"):
            self.take()
            left = ("op", "AND", left, self.comparison())
        return left

    def comparison(self) -> Expr:
        left = self.sum()
        if self.tok.kind == "op" and self.tok.text in ("=", "<>", "<", ">", "<=", ">="):
            op = self.take().text
            return ("op", op, left, self.sum())
        return left

    def sum(self) -> Expr:
        left = self.product()
        while self.tok.kind == "op" and self.tok.text in ("+", "-"):
            op = self.take().text
            left = ("op", op, left, self.product())
        return left

    def product(self) -> Expr:
        left = self.unary()
        while self.tok.kind == "op" and self.tok.text in ("*", "/"):
            op = self.take().text
            left = ("op", op, left, self.unary())
        return left

    def unary(self) -> Expr:
        if self.is_("-"):
            self.take()
            return ("neg", self.unary())
        if self.is_("NOT"):
            self.take()
            return ("not", self.unary())
        return self.primary()

    def primary(self) -> Expr:
        tok = self.tok
        if tok.kind == "num":
            self.take()
            return ("num", float(tok.text))
        if self.is_("TRUE") or self.is_("FALSE"):
            self.take()
            return ("bool", tok.text == "TRUE")
        if self.is_("("):
            self.take()
            inner = self.expr()
            self.expect(")")
            return inner
        if tok.kind == "name" and tok.text not in _KEYWORDS:
            self.take()
            return self.reference(tok.text)
        raise self.fail(f"expected a value, found {tok.text or 'the end of the file'!r}")


def parse_module(text: str, where: str = "module") -> Module:
    """The controller's check of a module; RapidError ``where:line: what`` for anything outside the subset."""
    parser = _Parser(text, where)
    try:
        module = parser.module()
        _check_references(module)
    except RecursionError:  # deeper than Python's stack (parentheses, IF in IF ...): refused like bad syntax
        raise RapidError(where, parser.tok.line, "nesting too deep") from None
    return module


def _check_references(module: Module) -> None:
    """Every name a routine uses is declared (the controller's reference check at load)."""
    known = {d.name for d in module.data} | _predefined_names()
    for routine in module.routines.values():
        names = known | {d.name for d in routine.local}
        for stmt, expr in _expressions(routine.body):
            for ref in _references(expr):
                if ref not in names and ref not in _loop_vars(routine.body):
                    raise RapidError(module.where, stmt.line, f"reference to unknown data {ref!r}")


def _predefined_names() -> set[str]:
    return {f"v{s}" for s in _SPEEDS} | {"vmax", "fine", "tool0", "wobj0"} | set(ZONEDATA) | set(SIGNALS)


def _loop_vars(body: list[_Stmt]) -> set[str]:
    out = set()
    for stmt in body:
        if stmt.kind == "for":
            out.add(str(stmt.args[0]))
        for nested in _bodies(stmt):
            out |= _loop_vars(nested)
    return out


def _bodies(stmt: _Stmt) -> list[list[_Stmt]]:
    if stmt.kind == "if":
        return [stmt.args[1], stmt.args[2]]  # type: ignore[list-item]
    if stmt.kind == "for":
        return [stmt.args[3]]  # type: ignore[list-item]
    return []


def _expressions(body: list[_Stmt]) -> Iterator[tuple[_Stmt, Expr]]:
    for stmt in body:
        if stmt.kind == "assign":
            yield stmt, stmt.args[0]  # type: ignore[misc]
            yield stmt, stmt.args[1]  # type: ignore[misc]
        elif stmt.kind == "if":
            yield stmt, stmt.args[0]  # type: ignore[misc]
        elif stmt.kind == "for":
            yield stmt, stmt.args[1]  # type: ignore[misc]
            yield stmt, stmt.args[2]  # type: ignore[misc]
        elif stmt.kind == "call":
            for arg in stmt.args[1]:  # type: ignore[attr-defined]
                yield stmt, arg
            for value in stmt.args[2].values():  # type: ignore[attr-defined]
                if value is not None:
                    yield stmt, value
        for nested in _bodies(stmt):
            yield from _expressions(nested)


def _references(expr: Expr) -> Iterator[str]:
    if expr[0] == "var":
        yield str(expr[1])
        if expr[2] is not None:
            yield from _references(expr[2])  # type: ignore[arg-type]
    elif expr[0] == "op":
        yield from _references(expr[2])  # type: ignore[arg-type]
        yield from _references(expr[3])  # type: ignore[arg-type]
    elif expr[0] in ("neg", "not"):
        yield from _references(expr[1])  # type: ignore[arg-type]
    elif expr[0] == "agg":
        for item in expr[1]:  # type: ignore[attr-defined]
            yield from _references(item)


# ------------------------------------------------------------------ execution


@dataclass
class _Data:
    type: str
    value: Value
    const: bool
    size: int | None  # array length, None for a scalar


class _Machine:
    def __init__(self, module: Module) -> None:
        self.module = module
        self.where = module.where
        self.line = 0
        self.scope: dict[str, _Data] = {}
        self.out: list[Instruction] = []
        self.triggers: dict[str, int] = {}  # the nozzle value each triggdata's TriggIO set, for its TriggL
        self.steps = 0  # statements and loop turns evaluated so far (MAX_STEPS)
        for name in _predefined_names():
            self.scope[name] = self._predefined(name)
        for decl in module.data:
            self.declare(decl)

    def fail(self, what: str) -> RapidError:
        return RapidError(self.where, self.line, what)

    @staticmethod
    def _predefined(name: str) -> _Data:
        if name == "fine":
            return _Data("zonedata", [True, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], True, None)
        if name in ZONEDATA:
            return _Data("zonedata", [False, *(float(v) for v in ZONEDATA[name])], True, None)
        if name == "vmax":
            return _Data("speeddata", [7000.0, 500.0, 5000.0, 1000.0], True, None)
        if name.startswith("v"):
            return _Data("speeddata", [float(name[1:]), 500.0, 5000.0, 1000.0], True, None)
        if name == "tool0":
            tool0: Value = [
                True,
                [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]],
                [0.001, [0.0, 0.0, 0.001], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0],
            ]
            return _Data("tooldata", tool0, True, None)
        return _Data("signaldo" if name in SIGNALS else "wobjdata", 0.0, True, None)

    def declare(self, decl: _Decl) -> None:
        self.line = decl.line
        size = None
        if decl.size is not None:
            count = self.evaluate(decl.size)
            if not isinstance(count, float) or count < 1 or count != int(count):
                raise self.fail(f"{decl.name}: array size must be a whole number >= 1")
            size = int(count)
        if decl.value is None:
            value: Value = [_default(decl.type) for _ in range(size)] if size else _default(decl.type)
        else:
            value = self.evaluate(decl.value)
            if size is not None:
                if not isinstance(value, list) or len(value) != size:
                    got = len(value) if isinstance(value, list) else 1
                    raise self.fail(f"{decl.name}{{{size}}} is given {got} values")
                for item in value:
                    _check_shape(decl.type, item, decl.name, self.fail)
            else:
                _check_shape(decl.type, value, decl.name, self.fail)
        self.scope[decl.name] = _Data(decl.type, value, decl.storage == "CONST", size)

    def evaluate(self, expr: Expr) -> Value:
        kind = expr[0]
        if kind == "num" or kind == "bool":
            return expr[1]  # type: ignore[return-value]
        if kind == "agg":
            return [self.evaluate(item) for item in expr[1]]  # type: ignore[attr-defined]
        if kind == "neg":
            return -self.number(expr[1])  # type: ignore[arg-type]
        if kind == "not":
            return not self.boolean(expr[1])  # type: ignore[arg-type]
        if kind == "var":
            data, value = self.lookup(expr)
            return value
        op, a, b = expr[1], expr[2], expr[3]
        if op in ("AND", "OR"):
            left, right = self.boolean(a), self.boolean(b)  # type: ignore[arg-type]
            return (left and right) if op == "AND" else (left or right)
        if op in ("=", "<>"):
            x, y = self.evaluate(a), self.evaluate(b)  # type: ignore[arg-type]
            if type(x) is not type(y):
                raise self.fail(f"'{op}' between a {_kind(x)} and a {_kind(y)}")
            return (x == y) if op == "=" else (x != y)
        x, y = self.number(a), self.number(b)  # type: ignore[arg-type]
        if op == "/" and y == 0:
            raise self.fail("division by zero")
        operations: dict[object, Callable[[float, float], Value]] = {
            "+": lambda p, q: p + q,
            "-": lambda p, q: p - q,
            "*": lambda p, q: p * q,
            "/": lambda p, q: p / q,
            "<": lambda p, q: p < q,
            ">": lambda p, q: p > q,
            "<=": lambda p, q: p <= q,
            ">=": lambda p, q: p >= q,
        }
        return operations[op](x, y)

    def number(self, expr: Expr) -> float:
        value = self.evaluate(expr)
        if isinstance(value, bool) or not isinstance(value, float):
            raise self.fail(f"expected a num, found a {_kind(value)}")
        return value

    def boolean(self, expr: Expr) -> bool:
        value = self.evaluate(expr)
        if not isinstance(value, bool):
            raise self.fail(f"expected a bool, found a {_kind(value)}")
        return value

    def lookup(self, expr: Expr) -> tuple[_Data, Value]:
        name, index, component = str(expr[1]), expr[2], expr[3]
        data = self.scope.get(name)
        if data is None:
            raise self.fail(f"reference to unknown data {name!r}")
        value = data.value
        if index is not None:
            value = value[self._slot(data, name, index)]  # type: ignore[index]
        elif data.size is not None:
            raise self.fail(f"{name} is an array: give an index ({name}{{i}})")
        if component is not None:
            value = value[self._component(data, str(component))]  # type: ignore[index]
        return data, value

    def _slot(self, data: _Data, name: str, index: object) -> int:
        if data.size is None:
            raise self.fail(f"{name} is not an array")
        i = self.number(index)  # type: ignore[arg-type]
        if i != int(i) or not 1 <= i <= data.size:
            raise self.fail(f"index {i:g} outside {name}{{1..{data.size}}}")
        return int(i) - 1

    def _component(self, data: _Data, component: str) -> int:
        names = COMPONENTS.get(data.type, ())
        if component not in names:
            raise self.fail(f"component {component!r} of {data.type} is outside the subset")
        return names.index(component)

    def assign(self, target: Expr, value: Value) -> None:
        name, index, component = str(target[1]), target[2], target[3]
        data = self.scope.get(name)
        if data is None:
            raise self.fail(f"reference to unknown data {name!r}")
        if data.const:
            raise self.fail(f"{name} is CONST")
        container: list[Value] | None = None
        key = 0
        if index is not None:
            container, key = data.value, self._slot(data, name, index)  # type: ignore[assignment]
        if component is not None:
            holder = container[key] if container is not None else data.value
            if not isinstance(holder, list):
                raise self.fail(f"{name} has no components")
            container, key = holder, self._component(data, str(component))
            if isinstance(value, bool) != isinstance(container[key], bool):
                raise self.fail(f"{name}.{component} takes a {_kind(container[key])}")
        else:
            if data.size is not None and index is None:
                raise self.fail(f"{name} is an array: assign its items ({name}{{i}} := ...)")
            _check_shape(data.type, value, name, self.fail)
        if container is None:
            data.value = value
        else:
            container[key] = value

    def run(self, routine: Routine) -> list[Instruction]:
        saved = dict(self.scope)
        for decl in routine.local:
            self.declare(decl)
        self.block(routine.body)
        self.scope = saved
        return self.out

    def step(self) -> None:
        self.steps += 1
        if self.steps > MAX_STEPS:
            raise self.fail(f"more than {MAX_STEPS} statements evaluated (a runaway loop)")

    def block(self, body: list[_Stmt]) -> None:
        for stmt in body:
            self.line = stmt.line
            self.step()
            if stmt.kind == "assign":
                self.assign(stmt.args[0], self.evaluate(stmt.args[1]))  # type: ignore[arg-type]
            elif stmt.kind == "if":
                cond, then, other = stmt.args
                self.block(then if self.boolean(cond) else other)  # type: ignore[arg-type]
            elif stmt.kind == "for":
                self.loop(stmt)
            else:
                self.call(stmt)

    def loop(self, stmt: _Stmt) -> None:
        var, start, stop, body = stmt.args
        first, last = self.number(start), self.number(stop)  # type: ignore[arg-type]
        name = str(var)
        outer = self.scope.get(name)
        step = 1.0 if last >= first else -1.0
        i = first
        while (i <= last) if step > 0 else (i >= last):
            self.step()  # a turn counts, so that an empty body is bounded too
            self.scope[name] = _Data("num", i, True, None)  # the loop variable is read-only
            self.block(body)  # type: ignore[arg-type]
            self.line = stmt.line
            i += step
        if outer is None:
            self.scope.pop(name, None)
        else:
            self.scope[name] = outer

    def call(self, stmt: _Stmt) -> None:
        name, args, switches = stmt.args
        if len(self.out) >= MAX_INSTRUCTIONS:
            raise self.fail(f"more than {MAX_INSTRUCTIONS} motion and I/O instructions")
        args = list(args)  # type: ignore[call-overload]
        if name in ("ConfL", "SingArea"):
            if name == "ConfL" and "On" in switches:  # type: ignore[operator]
                raise self.fail("ConfL \\On is outside the subset (the twin follows ConfL \\Off)")
            return
        if name == "SetDO":
            self.out.append(SetOutput(self._signal(args[0]), self._digital(args[1]), stmt.line))
        elif name == "TriggIO":
            trig, distance, value = args
            self._typed(trig, "triggdata")
            if self.number(distance) != 0:
                raise self.fail("TriggIO at a distance other than 0 is outside the subset")
            self._signal(switches["DOp"])  # type: ignore[index]
            self.triggers[_name(trig)] = self._digital(value)
        else:
            trig_value = None
            if name == "TriggL":
                target, speed, trig, zone, tool = args
                self._typed(trig, "triggdata")
                if _name(trig) not in self.triggers:
                    raise self.fail(f"TriggL with {_name(trig)}, which no TriggIO has set")
                trig_value = self.triggers[_name(trig)]
            else:
                target, speed, zone, tool = args
            self.out.append(
                MoveInstruction(
                    str(name),
                    self._target(target),
                    float(self._typed(speed, "speeddata")[0]),  # type: ignore[index, arg-type]
                    *self._zone(zone),
                    self._tool(tool),
                    trig_value,
                    stmt.line,
                )
            )

    def _typed(self, expr: object, type_name: str) -> Value:
        if not (isinstance(expr, tuple) and expr[0] == "var"):
            raise self.fail(f"expected {type_name} data")
        data, value = self.lookup(expr)
        if data.type != type_name or expr[3] is not None:
            raise self.fail(f"{expr[1]} is {data.type}, expected {type_name}")
        return value

    def _signal(self, expr: object) -> str:
        if not (isinstance(expr, tuple) and expr[0] == "var" and expr[1] in SIGNALS):
            raise self.fail(f"the only digital output is {', '.join(SIGNALS)}")
        return str(expr[1])

    def _digital(self, expr: object) -> int:
        value = self.number(expr)  # type: ignore[arg-type]
        if value not in (0.0, 1.0):
            raise self.fail(f"a digital output takes 0 or 1, not {value:g}")
        return int(value)

    def _target(self, expr: object) -> Target:
        value = self._typed(expr, "robtarget")
        trans, rot, conf = value[0], value[1], value[2]  # type: ignore[index]
        quat = np.asarray(rot, float)
        if quaternion_norm_error(quat, 1e-4) is not None:
            raise self.fail(f"{expr[1]}: orientation {quat.tolist()} is not a unit quaternion")  # type: ignore[index]
        pose = pose_from_robtarget(np.asarray(trans, float), quat / np.linalg.norm(quat))
        return Target(pose, tuple(int(c) for c in conf))  # type: ignore[arg-type, union-attr]

    def _zone(self, expr: object) -> tuple[float, bool]:
        value = self._typed(expr, "zonedata")
        return float(value[1]), bool(value[0])  # type: ignore[index, arg-type]

    def _tool(self, expr: object) -> Tool:
        value = self._typed(expr, "tooldata")
        robhold, frame, load = _items(value, 3)
        if robhold is not True:
            raise self.fail(f"{expr[1]}: a stationary tool (robhold FALSE) is outside the subset")  # type: ignore[index]
        trans, rot = _items(frame, 2)
        mass, cog = _number(_items(load, 6)[0]), _items(_items(load, 6)[1], 3)
        if mass <= 0:
            raise self.fail(f"{expr[1]}: tool load mass {mass:g} kg, expected > 0")  # type: ignore[index]
        quat = np.asarray(rot, float)
        pose = pose_from_robtarget(np.asarray(trans, float), quat / np.linalg.norm(quat))
        cx, cy, cz = (_number(c) / 1000.0 for c in cog)
        return Tool(pose, mass, (cx, cy, cz))


# shapes of the aggregates: "n" a num, "b" a bool, a list of shapes, ("n", k) k nums
_SHAPES: dict[str, object] = {
    "num": "n",
    "bool": "b",
    "robtarget": [("n", 3), ("n", 4), ("n", 4), ("n", 6)],
    "tooldata": ["b", [("n", 3), ("n", 4)], ["n", ("n", 3), ("n", 4), "n", "n", "n"]],
    "speeddata": ("n", 4),
    "zonedata": ["b", "n", "n", "n", "n", "n", "n"],
    "triggdata": "t",
}


def _default(type_name: str) -> Value:
    """The value of a declared VAR without one (RAPID's zeros)."""

    def zero(shape: object) -> Value:
        if shape == "b":
            return False
        if shape in ("n", "t"):
            return 0.0
        if isinstance(shape, tuple):
            return [0.0] * int(shape[1])
        return [zero(s) for s in shape]  # type: ignore[attr-defined]

    return zero(_SHAPES[type_name])


def _check_shape(type_name: str, value: Value, name: str, fail: Callable[[str], RapidError]) -> None:
    def fits(shape: object, v: Value) -> bool:
        if shape == "b":
            return isinstance(v, bool)
        if shape == "n":
            return isinstance(v, float) and math.isfinite(v) or v == 9e9
        if shape == "t":
            return False
        if isinstance(shape, tuple):
            return isinstance(v, list) and len(v) == shape[1] and all(fits("n", x) for x in v)
        shapes = list(shape)  # type: ignore[call-overload]
        return isinstance(v, list) and len(v) == len(shapes) and all(fits(s, x) for s, x in zip(shapes, v, strict=True))

    if not fits(_SHAPES[type_name], value):
        raise fail(f"{name}: not a {type_name} value")


def _items(value: Value, count: int) -> list[Value]:
    """The items of an aggregate checked by _check_shape (count of them)."""
    assert isinstance(value, list) and len(value) == count
    return value


def _number(value: Value) -> float:
    assert isinstance(value, float) and not isinstance(value, bool)
    return value


def _name(expr: object) -> str:
    """The data name of a reference (a triggdata item: name{index} counts as the name)."""
    return str(expr[1]) if isinstance(expr, tuple) else str(expr)


def _kind(value: Value) -> str:
    return "bool" if isinstance(value, bool) else "num" if isinstance(value, float) else "aggregate"


def run_routine(module: Module, routine: str) -> list[Instruction]:
    """The motion and I/O instructions of a parameterless routine, in program order; RapidError on a
    run-time error (the line and what; more than MAX_STEPS statements evaluated is one), and on a routine
    the module does not have (line 0: the module as a whole)."""
    found = module.routines.get(routine.lower())
    if found is None:
        known = ", ".join(r.name for r in module.routines.values()) or "none"
        raise RapidError(module.where, 0, f"module {module.name} has no routine {routine} (it has: {known})")
    machine = _Machine(module)
    try:
        return machine.run(found)
    except RecursionError:
        raise machine.fail("nesting too deep") from None
