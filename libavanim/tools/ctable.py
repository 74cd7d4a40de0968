"""What the table generators (gen_tables.py, gen_gate_lut.py) share: float32
values as C literals, and the command line that writes a rendered file."""
import argparse
import sys

import numpy as np


def c_float(v):
    """Shortest decimal that reads back as the same float32, as a C literal."""
    text = np.format_float_scientific(np.float32(v), unique=True, trim="0")
    mantissa, exponent = text.split("e")
    if "." not in mantissa:
        mantissa += ".0"
    return "%se%s%sf" % (mantissa, exponent[0], exponent[1:].lstrip("0") or "0")


def c_rows(values, per_line, group=None):
    """The lines of a C array initialiser, 4 spaces in: ``per_line`` values
    a line, each a float literal with its comma, separated by one space, and
    by two between groups of ``group`` values (default: one group a line)."""
    group = group or per_line
    lines = []
    for i in range(0, len(values), per_line):
        cells = ["%s," % c_float(v) for v in values[i:i + per_line]]
        groups = [" ".join(cells[j:j + group]) for j in range(0, len(cells), group)]
        lines.append("    " + "  ".join(groups))
    return lines


def main(description, make_text):
    """``-o FILE`` or standard output: the text ``make_text()`` renders."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("-o", "--output", help="write here instead of stdout")
    args = ap.parse_args()
    text = make_text()
    if args.output:
        with open(args.output, "w", encoding="ascii", newline="\n") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
