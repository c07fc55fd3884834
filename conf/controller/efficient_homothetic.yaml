# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=efficient_homothetic --cfg job
name: efficient_homothetic
description: "Efficient homothetic tube (thesis sec. 2.8; the two readings in docs/design-notes.md): free centre and dilation, split inclusion without X0 vertices"
