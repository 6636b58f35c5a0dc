"""The plugin surface's implementation. Plugin authors import :mod:`ehcli.api`.

Layer: the bottom one; imports nothing of ehcli but :mod:`ehcli.errors`.
"""
