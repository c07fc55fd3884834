# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run uncertainty=set_membership --cfg job
name: set_membership
description: "Fixed-complexity set-membership identification (hypercube, nested) + projected LMS point estimate"
