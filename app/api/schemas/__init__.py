"""Pydantic request/response models, one module per feature, named <Entity>Create/Update/Read."""
