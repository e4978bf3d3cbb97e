"""Evaluation of runs (`dreamsac evaluate`), reports of many runs (`dreamsac report`) and
multi-run sweeps (`dreamsac sweep`)."""
