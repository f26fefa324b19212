"""Data: ROS bags -> memory-mapped datasets -> contract batches (:mod:`mammoth.data.batch`).

Entry points: :class:`mammoth.data.bags.writer.BagWriter`, :func:`mammoth.data.sources.load_source`,
:func:`mammoth.data.preprocess.preprocess_bags`, :func:`mammoth.data.storage.open_dataset`,
:class:`mammoth.data.datamodule.MammothDataModule`, :func:`mammoth.data.gnm_import.import_gnm` and the
``mammoth-data`` CLI (:mod:`mammoth.data.cli`). Submodules are imported lazily by their users, so
importing :mod:`mammoth.data` stays cheap.
"""
