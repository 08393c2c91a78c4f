"""Stage 1, system identification: excitation runs, gap repair, and a two-stage NARX model.

May import: plant.
"""
