"""The benchmark of the paper's Table I on our data: sequences, methods, cached runs, report and figures.

May import: anything but cli, ros
"""
