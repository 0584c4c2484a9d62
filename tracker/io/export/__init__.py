"""Exports of a result: BVH, CSV and animated glTF."""
