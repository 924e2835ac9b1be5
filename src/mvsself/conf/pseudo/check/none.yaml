# @package pseudo
# Every label kept as the round made it (the paper's).
check: null
