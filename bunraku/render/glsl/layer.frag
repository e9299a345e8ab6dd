// Textures hold premultiplied alpha (mipmaps built in premultiplied space); blending is
// ONE, ONE_MINUS_SRC_ALPHA ("over"), so opacity scales all four channels.
precision highp float;
in vec2 v_uv;
uniform sampler2D u_tex;
uniform float u_opacity;
out vec4 o_color;

void main() {
    o_color = texture(u_tex, v_uv) * u_opacity;
}
