#!/usr/bin/python3
"""Inputs and output checks for the vdt_schedule example's tests.

usage: schedule_check.py noise OUT.npy COUNT     standard normals for --noise (float64 .npy)
       schedule_check.py svg FILE.svg PANELS POINTS DATA
                                                 the SVG has PANELS panels, each with the DATA
                                                 points of the toy set and POINTS samples, all finite
"""
import math
import sys
import xml.etree.ElementTree as ET

import numpy as np

SVG = "{http://www.w3.org/2000/svg}"


def main(argv):
    if len(argv) >= 4 and argv[1] == "noise":
        np.save(argv[2], np.random.default_rng(1).standard_normal(int(argv[3])))
        return 0
    if len(argv) == 6 and argv[1] == "svg":
        panels, points, data = map(int, argv[3:])
        root = ET.parse(argv[2]).getroot()
        circles = root.findall(SVG + "circle")
        titles = [t.text for t in root.findall(SVG + "text")]
        assert len(titles) == panels, titles
        assert len(circles) == panels * (points + data), len(circles)
        assert all(math.isfinite(float(c.get("cx"))) and math.isfinite(float(c.get("cy"))) for c in circles)
        print("svg:", "; ".join(titles))
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
