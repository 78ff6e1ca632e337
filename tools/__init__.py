"""Consumers and front ends of recordings and splits.

Restoration (:mod:`.restoration`, the deblurring methods), metrics (:mod:`.metrics`: FD-AROC and
image quality), the benchmark and its report (:mod:`.benchmark`, :mod:`.report`), plots, the
viewer (:mod:`.viewer`) and the command line (:mod:`.cli`). May import every other package.
"""
