# Leaf litter everywhere, moderate trunks, bushes: "leafy with no clear trail".
world:
  biome: leafy_no_trail
  trail: {enabled: false}
  leaf_litter: 0.85
  micro_relief: 0.01
  obstacles:
    trunks: {density: 0.025}
    bushes: {density: 0.012}
    logs: {density: 0.004}
