name: none
description: "No scenario: the true plant does not change over time"
