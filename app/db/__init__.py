"""Storage: SQLAlchemy models, engine/transactions and Alembic migrations."""
