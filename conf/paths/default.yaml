root_dir: ${oc.env:MAMMOTH_ROOT,.}
cache_dir: ${oc.env:MAMMOTH_CACHE,${paths.root_dir}/.cache/mammoth}   # embedded simulator data lives here
data_dir: ${paths.root_dir}/data
output_dir: ${hydra:runtime.output_dir}
