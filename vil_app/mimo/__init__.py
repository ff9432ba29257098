"""mimo stage."""
