"""The shipped config files, installed as the package data `exoctl.shipped`.

This folder is their source; `exoctl config init DIR` copies them out for editing.
"""
