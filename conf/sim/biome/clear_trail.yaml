# A clear dirt trail through sparser woods; rough patches and ditches beside it.
world:
  biome: clear_trail
  trail: {enabled: true}
  leaf_litter: 0.1
  rough: {count: 5}
  obstacles:
    trunks: {density: 0.02}
    rocks: {density: 0.008}
