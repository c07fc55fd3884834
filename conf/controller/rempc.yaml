# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=rempc --cfg job
name: rempc
description: "Ch. 3 comparator: raempc without adaptation (theta_hat = prior centre, Omega = Omega_0 throughout)"
