#!/usr/bin/env python
"""Draw the paper's Fig. 4, 5 and 6 for Example 2 as PNG files."""

import argparse

from hil.plots import example2

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="example2-figures", help="output folder")
    for path in example2(ap.parse_args().out):
        print(path)
