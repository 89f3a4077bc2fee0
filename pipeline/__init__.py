"""Everything before the model: raw recordings and maps -> staged tables -> samples.

This package never imports torch or ``model``: staging and sampling stay light.
"""
