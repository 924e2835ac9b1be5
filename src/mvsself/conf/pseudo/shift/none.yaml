# @package pseudo
# The labels as the round made them (the paper's).
shift: null
