"""Wire formats of navtiles: pydantic models, the single source of the JSON Schemas, OpenAPI and web/ types."""
