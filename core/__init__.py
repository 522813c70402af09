"""Goral's engine: scene arrays in, radiosity, corner radiance and images out. Never imports bpy."""
