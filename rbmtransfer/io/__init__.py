"""Saved models: a trained mapping's state, config, kind and library version in ONE .npz file.

`save` and `load` (`saveload`); the file's format, its metadata and the version policy
(`fileformat`); the state pytree as JSON nodes plus arrays, and back (`tree`). Loading a
file never runs code and never imports a module outside `rbmtransfer` unless allowed.
"""
from rbmtransfer.io import fileformat, saveload, tree
from rbmtransfer.io.fileformat import FORMAT, FORMAT_VERSION
from rbmtransfer.io.saveload import load, save

__all__ = ["save", "load", "FORMAT_VERSION", "FORMAT", "fileformat", "saveload", "tree"]
