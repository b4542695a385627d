"""How rgiwm's command-line tools take their arguments and fail. No ROS import.

The rule for every input: a bad value gives one line on stderr that names the argument or field and
the allowed range, exit code 2, and no traceback. Genuine bugs still show their traceback.

- :class:`ArgumentParser`: argparse, but an error is one line,
  ``PROG: error: argument --duration: must be a finite number > 0, got 'nan'``, exit 2 (argparse
  itself prints the whole usage first);
- argument types that check ranges (argparse names the argument in front of their message):
  :func:`finite_float`, :func:`int_range`, :func:`existing_file`, :func:`existing_dir`,
  :func:`safe_name`, :func:`output_file`;
- :func:`node_file_arguments`: the files a node takes (``--params-file PATH``,
  ``--scenario-file PATH``) as plain command-line arguments outside ``--ros-args``;
- :func:`run_cli`: runs a ``main(argv)`` and turns the *expected* error classes (ParameterError,
  OSError such as a missing or unwritable file, and the tools' own error classes, e.g. a bag
  that cannot be read) into one line and exit 2; anything else propagates (traceback, exit 1).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path
from typing import Any, NoReturn
from collections.abc import Callable, Mapping, Sequence

from rgiwm_common.params import ParameterError, short_repr

__all__ = ['ArgumentParser', 'finite_float', 'int_range', 'existing_file', 'existing_dir',
           'output_file', 'safe_name', 'SAFE_NAME_PATTERN', 'check_safe_name', 'one_line',
           'run_cli', 'EXIT_BAD_INPUT', 'node_file_arguments', 'NODE_FILE_FLAGS']

#: Exit code of every rgiwm tool for bad input (argparse's own convention).
EXIT_BAD_INPUT = 2

#: A name that may become one path component (scenario names, bag names): no '/', no '..',
#: no leading '.' or '-', at most 64 characters.
SAFE_NAME_PATTERN = r'[A-Za-z0-9][A-Za-z0-9_.-]{0,63}'
_SAFE_NAME = re.compile(SAFE_NAME_PATTERN)


def one_line(text: object, limit: int = 400) -> str:
    """``text`` with every run of whitespace (newlines too) collapsed to one space, cut to
    ``limit`` characters."""
    s = ' '.join(str(text).split())
    return s if len(s) <= limit else s[:limit - 3] + '...'


class ArgumentParser(argparse.ArgumentParser):
    """argparse.ArgumentParser whose errors are one line on stderr and exit code 2.

    A value such as ``-1e-9`` or ``-inf`` is taken as a (negative) number, so that its type
    check names the range, rather than as an unknown option (argparse knows only ``-1``, ``-.5``).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(
            r'^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$', re.IGNORECASE)

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT,
                  f'{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n')


def _num(x: float | int) -> str:
    return str(x) if isinstance(x, int) else f'{x:g}'


def _range_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f'in {"(" if lo_open else "["}{_num(lo)}, {_num(hi)}{")" if hi_open else "]"}'
    if lo is not None:
        return f'{">" if lo_open else ">="} {_num(lo)}'
    if hi is not None:
        return f'{"<" if hi_open else "<="} {_num(hi)}'
    return 'any'


def finite_float(lo: float | None = None, hi: float | None = None, lo_open: bool = False,
                 hi_open: bool = False, unit: str = '') -> Callable[[str], float]:
    """An argparse type: a finite float in the range given (``lo_open``: ``> lo``)."""
    rng = _range_text(lo, hi, lo_open, hi_open)
    what = f'a finite number {rng}' if rng != 'any' else 'a finite number'
    what += f' {unit}' if unit else ''

    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'must be {what}, got {short_repr(text)}') from None
        ok = math.isfinite(x)
        if ok and lo is not None:
            ok = x > lo if lo_open else x >= lo
        if ok and hi is not None:
            ok = x < hi if hi_open else x <= hi
        if not ok:
            raise argparse.ArgumentTypeError(f'must be {what}, got {short_repr(text)}')
        return x
    parse.__name__ = 'finite_float'
    return parse


def int_range(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in ``[lo, hi]`` (either end may be open-ended: None)."""
    rng = _range_text(lo, hi, False, False)
    what = f'an integer {rng}' if rng != 'any' else 'an integer'

    def parse(text: str) -> int:
        try:
            x = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f'must be {what}, got {short_repr(text)}') from None
        if (lo is not None and x < lo) or (hi is not None and x > hi):
            raise argparse.ArgumentTypeError(f'must be {what}, got {short_repr(text)}')
        return x
    parse.__name__ = 'int_range'
    return parse


def existing_file(text: str) -> Path:
    """An argparse type: a path to an existing regular file that this process may read."""
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f'{text}: no such file' if not path.exists()
                                         else f'{text}: not a regular file')
    try:
        with path.open('rb'):
            pass
    except OSError as err:
        raise argparse.ArgumentTypeError(f'{text}: cannot read: {err.strerror}') from None
    return path


def existing_dir(text: str) -> Path:
    """An argparse type: a path to an existing directory."""
    path = Path(text)
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f'{text}: no such directory' if not path.exists()
                                         else f'{text}: not a directory')
    return path


def output_file(text: str) -> Path:
    """An argparse type: a file to write, whose parent directory exists (``-`` is kept)."""
    path = Path(text)
    if text != '-':
        if path.is_dir():
            raise argparse.ArgumentTypeError(f'{text}: is a directory, expected a file name')
        if not path.parent.is_dir():
            raise argparse.ArgumentTypeError(f'{text}: directory {path.parent} does not exist')
    return path


def check_safe_name(name: object, where: str) -> str:
    """``name`` if it is a safe path component (SAFE_NAME_PATTERN), else ParameterError."""
    if not isinstance(name, str) or not _SAFE_NAME.fullmatch(name) or '..' in name:
        raise ParameterError(f'{where}: must match {SAFE_NAME_PATTERN} (letters, digits, _ . -; '
                             f'no "/" or ".."), got {short_repr(name)}')
    return name


def safe_name(text: str) -> str:
    """An argparse type: a name that may become one path component (see SAFE_NAME_PATTERN)."""
    try:
        return check_safe_name(text, 'name')
    except ParameterError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix('name: ')) from None


def run_cli(main: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None,
            prog: str | None = None, expected: tuple[type[BaseException], ...] = ()) -> int:
    """Run ``main(argv)`` and return its exit code; an expected error is one line and 2.

    Expected: ParameterError (what validation raises), OSError
    (missing, unreadable or unwritable files, a full disk) and the classes in ``expected``.
    Other exceptions are bugs: they propagate with their traceback (Python exits 1).
    """
    prog = prog or Path(sys.argv[0]).name
    try:
        return int(main(argv) or 0)
    except (ParameterError, OSError, *expected) as err:
        text = str(err)
        if isinstance(err, OSError) and err.filename is not None and str(err.filename) not in text:
            text = f'{err.filename}: {text}'
        print(f'{prog}: error: {one_line(text)}', file=sys.stderr, flush=True)
        return EXIT_BAD_INPUT


#: The file arguments of rgiwm's nodes -> the ROS parameter each stands in for.
NODE_FILE_FLAGS = {'--params-file': 'params_file', '--scenario-file': 'scenario_file'}


def node_file_arguments(argv: Sequence[str], params: Mapping[str, str] | None = None
                        ) -> dict[str, str]:
    """The files a node takes, from its plain command-line arguments: ``{'params_file': PATH,
    'scenario_file': PATH}`` for ``--params-file PATH`` / ``--scenario-file PATH`` given
    outside ``--ros-args ... [--]`` (``argv[0]`` is the program).

    Why not ``-p params_file:=PATH``: rcl reads the value of ``-p`` as YAML, so a path with
    `` #`` is cut there (a comment), one with ``: `` or quotes is another value or an error,
    and the node silently reads another file. A plain argument reaches the node byte for byte
    (execve), whatever characters the path has. ``params``: the ROS parameters' values of the
    same files (``''`` = not given); a file given both ways is refused (which one was meant?).
    Raises ParameterError (one line) for an unknown argument or a flag without a path.
    """
    plain: list[str] = []
    in_ros = False
    for arg in list(argv)[1:]:
        if arg == '--ros-args':
            in_ros = True
        elif in_ros and arg == '--':
            in_ros = False
        elif not in_ros:
            plain.append(arg)
    out: dict[str, str] = {}
    i = 0
    while i < len(plain):
        flag = plain[i]
        if flag not in NODE_FILE_FLAGS:
            raise ParameterError(f'{flag}: unknown argument (known: '
                                 f'{", ".join(NODE_FILE_FLAGS)}, then --ros-args ...)')
        if i + 1 >= len(plain) or not plain[i + 1]:
            raise ParameterError(f'{flag}: needs a path')
        out[NODE_FILE_FLAGS[flag]] = plain[i + 1]
        i += 2
    for name, value in (params or {}).items():
        if value and name in out:
            flag = next(f for f, n in NODE_FILE_FLAGS.items() if n == name)
            raise ParameterError(f'{flag} and the ROS parameter {name} are both given: give '
                                 f'the file once ({flag} PATH)')
        if value:
            out[name] = value
    return out
