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
