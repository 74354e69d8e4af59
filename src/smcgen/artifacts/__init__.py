"""Artifact sets on disk: the manifest (`manifest`), the compile cache, trust records and generations
(`cache`), writing a set (`writer`) and the files the CLI reads and writes (`files`).
"""
