"""Annotation files: a data set's scene layouts to and from the formats labelling tools use."""
