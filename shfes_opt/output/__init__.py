"""Result files: one folder writer (built beside the target, swapped in whole, one writer at a time), one JSON
encoder, CSV and PNG bytes, and the refusal of NaN and infinity (:mod:`.files`)."""
