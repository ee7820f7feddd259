"""Storage: SQLAlchemy models, engines, migrations and packed run data."""
