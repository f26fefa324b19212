# Dense trunks, no trail: the paper's "cluttered" environment.
world:
  biome: cluttered_forest
  trail: {enabled: false}
  leaf_litter: 0.25
  obstacles:
    trunks: {density: 0.065}
    bushes: {density: 0.006}
