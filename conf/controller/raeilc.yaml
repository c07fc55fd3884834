# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=raeilc --cfg job
name: raeilc
description: "Ch. 4 Algorithm 4: shrinking-horizon tube NLP (CasADi/IPOPT), partitioned learning, q-tube prefix, benchmark"
