# No logger: trainer.logger=false
_target_: null
