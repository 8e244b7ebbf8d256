"""Annotation aliases shared by the modules."""

import numbers

# A size, count or capacity. The code asks for an int and checks it with check_positive_int,
# whose message names the parameter and its value; the annotation admits every real number
# (numpy integers included) so that the run-time type checks of the tests let a float such
# as 2.5 through to that message instead of answering first.
Count = numbers.Real
