// Textures hold premultiplied alpha (mipmaps built in premultiplied space); blending is
// ONE, ONE_MINUS_SRC_ALPHA ("over"), so opacity scales all four channels.
// A clipped layer (Layer.masks) reads its mask's coverage from u_mask, a target the size
// of the framebuffer into which the mask layers were drawn "over" (alpha = their union).
precision highp float;
in vec2 v_uv;
uniform sampler2D u_tex;
uniform float u_opacity;
uniform sampler2D u_mask;
uniform int u_mask_mode;  // 0: unclipped, 1: inside the mask, 2: outside (inverted)
out vec4 o_color;

void main() {
    vec4 c = texture(u_tex, v_uv) * u_opacity;
    if (u_mask_mode != 0) {
        float m = texelFetch(u_mask, ivec2(gl_FragCoord.xy), 0).a;
        c *= u_mask_mode == 1 ? m : 1.0 - m;
    }
    o_color = c;
}
